# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: bottle
force_scale:
- 5.632201314167456
- 5.632201314167456
- 5.632201314167456
firmly_held_below: 0.436762406227209
slipped_above: 0.5954710778087288
source: sim calibration, 50 samples, seed 0, nominal bottle preset with the object
  file's constants (tic_experiment.band)
created: '2026-12-25T07:51:21+00:00'
