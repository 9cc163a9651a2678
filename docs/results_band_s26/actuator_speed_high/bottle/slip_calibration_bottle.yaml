# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: bottle
force_scale:
- 5.6023155453139895
- 5.6023155453139895
- 5.6023155453139895
firmly_held_below: 0.43757362659986504
slipped_above: 0.594778422225169
source: sim calibration, 50 samples, seed 0, nominal bottle preset with actuator_speed_per_s
  x 3.5 (tic_experiment.band)
created: '2026-12-25T08:07:30+00:00'
