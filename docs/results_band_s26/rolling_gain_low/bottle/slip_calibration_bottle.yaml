# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: bottle
force_scale:
- 5.635447937344613
- 5.635447937344613
- 5.635447937344613
firmly_held_below: 0.4373393396795054
slipped_above: 0.5949785709736208
source: sim calibration, 50 samples, seed 0, nominal bottle preset with roll_gain_rad
  x 0.5 (tic_experiment.band)
created: '2026-12-25T08:00:50+00:00'
