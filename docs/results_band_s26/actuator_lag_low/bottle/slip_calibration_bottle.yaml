# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: bottle
force_scale:
- 5.724701832797663
- 5.724701832797663
- 5.724701832797663
firmly_held_below: 0.44049682583951394
slipped_above: 0.5922740121327521
source: sim calibration, 50 samples, seed 0, nominal bottle preset with actuator_time_constant_s
  x 0.4 (tic_experiment.band)
created: '2026-12-25T08:09:49+00:00'
