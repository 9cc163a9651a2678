# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: bottle
force_scale:
- 5.4804795472304635
- 5.4804795472304635
- 5.4804795472304635
firmly_held_below: 0.45471887349906076
slipped_above: 0.5798965560086814
source: sim calibration, 50 samples, seed 0, nominal bottle preset with fsr_active_width_m
  x 0.648649 (tic_experiment.band)
created: '2026-12-25T07:58:35+00:00'
