# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: bottle
force_scale:
- 4.351759552147267
- 4.351759552147267
- 4.351759552147267
firmly_held_below: 0.2896461178558268
slipped_above: 0.707112946428767
source: sim calibration, 50 samples, seed 0, nominal bottle preset with viscous_friction_s_per_m
  x 2.5 (tic_experiment.band)
created: '2026-12-24T21:34:40+00:00'
