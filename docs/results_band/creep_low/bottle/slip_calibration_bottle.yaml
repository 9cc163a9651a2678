# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: bottle
force_scale:
- 6.117848140704144
- 6.117848140704144
- 6.117848140704144
firmly_held_below: 0.4915958914012192
slipped_above: 0.5462148003513487
source: sim calibration, 50 samples, seed 0, nominal bottle preset with viscous_friction_s_per_m
  x 0.25 (tic_experiment.band)
created: '2026-12-24T21:29:26+00:00'
