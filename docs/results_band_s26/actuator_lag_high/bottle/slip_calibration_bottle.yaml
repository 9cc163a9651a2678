# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: bottle
force_scale:
- 5.624627818099155
- 5.624627818099155
- 5.624627818099155
firmly_held_below: 0.43770085076032045
slipped_above: 0.594669700494518
source: sim calibration, 50 samples, seed 0, nominal bottle preset with actuator_time_constant_s
  x 2 (tic_experiment.band)
created: '2026-12-25T08:11:59+00:00'
