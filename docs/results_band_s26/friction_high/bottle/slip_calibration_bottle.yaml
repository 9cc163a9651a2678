# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: bottle
force_scale:
- 3.9797397055024257
- 3.9797397055024257
- 3.9797397055024257
firmly_held_below: 0.3517988458066148
slipped_above: 0.6629507664408913
source: sim calibration, 50 samples, seed 0, nominal bottle preset with friction_coefficient
  x 1.25 (tic_experiment.band)
created: '2026-12-25T07:56:36+00:00'
