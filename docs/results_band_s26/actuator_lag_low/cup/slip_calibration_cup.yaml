# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: cup
force_scale:
- 4.976305871720319
- 4.976305871720319
- 4.976305871720319
firmly_held_below: 0.49325659130251803
slipped_above: 0.5446407912087228
source: sim calibration, 50 samples, seed 0, nominal cup preset with actuator_time_constant_s
  x 0.4 (tic_experiment.band)
created: '2026-12-25T08:08:32+00:00'
