# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: cup
force_scale:
- 3.914673482540289
- 3.914673482540289
- 3.914673482540289
firmly_held_below: 0.42383380967074796
slipped_above: 0.6063752317862867
source: sim calibration, 100 samples, seed 0, nominal cup preset with friction_coefficient
  x 1.25 (tic_experiment.band)
created: '2026-12-25T07:55:36+00:00'
