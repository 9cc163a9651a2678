# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: bottle
force_scale:
- 5.6069436146803096
- 5.6069436146803096
- 5.6069436146803096
firmly_held_below: 0.44068715930844954
slipped_above: 0.5921104854979303
source: sim calibration, 50 samples, seed 0, nominal bottle preset with palm_normal_force_n
  x 2.5, pad_hysteresis_loss x 2.5 (tic_experiment.band)
created: '2026-12-25T07:53:16+00:00'
