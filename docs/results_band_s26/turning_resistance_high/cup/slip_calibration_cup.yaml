# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: cup
force_scale:
- 4.975348330053287
- 4.975348330053287
- 4.975348330053287
firmly_held_below: 0.49107243207697115
slipped_above: 0.5467098713772162
source: sim calibration, 50 samples, seed 0, nominal cup preset with palm_normal_force_n
  x 2.5, pad_hysteresis_loss x 2.5 (tic_experiment.band)
created: '2026-12-25T07:52:14+00:00'
