# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: cup
force_scale:
- 4.691765756317232
- 4.691765756317232
- 4.691765756317232
firmly_held_below: 0.48575897695645454
slipped_above: 0.5517065631050445
source: sim calibration, 50 samples, seed 0, nominal cup preset with roll_gain_rad
  x 0.5 (tic_experiment.band)
created: '2026-12-25T07:59:37+00:00'
