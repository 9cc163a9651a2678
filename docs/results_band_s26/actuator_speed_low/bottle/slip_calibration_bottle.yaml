# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: bottle
force_scale:
- 5.644161979486139
- 5.644161979486139
- 5.644161979486139
firmly_held_below: 0.43770383094794824
slipped_above: 0.5946671534208887
source: sim calibration, 50 samples, seed 0, nominal bottle preset with actuator_speed_per_s
  x 0.75 (tic_experiment.band)
created: '2026-12-25T08:05:10+00:00'
