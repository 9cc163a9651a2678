# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: cup
force_scale:
- 4.824929490760332
- 4.824929490760332
- 4.824929490760332
firmly_held_below: 0.4744509608040807
slipped_above: 0.5621703031321125
source: sim calibration, 50 samples, seed 0, nominal cup preset with actuator_speed_per_s
  x 3.5 (tic_experiment.band)
created: '2026-12-25T08:06:19+00:00'
