# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: bottle
force_scale:
- 5.645696796963623
- 5.645696796963623
- 5.645696796963623
firmly_held_below: 0.43662690382921593
slipped_above: 0.5955866768177962
source: sim calibration, 50 samples, seed 0, nominal bottle preset with palm_normal_force_n
  x 0.25, pad_hysteresis_loss x 0.25 (tic_experiment.band)
created: '2026-12-25T07:49:31+00:00'
