# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: bottle
force_scale:
- 6.804778205868206
- 6.804778205868206
- 6.804778205868206
firmly_held_below: 0.4355053637345433
slipped_above: 0.5965423944061842
source: sim calibration, 50 samples, seed 0, nominal bottle preset with friction_coefficient
  x 0.75 (tic_experiment.band)
created: '2026-12-25T07:54:56+00:00'
