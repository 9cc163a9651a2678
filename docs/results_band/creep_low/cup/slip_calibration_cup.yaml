# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: cup
force_scale:
- 5.214570060974902
- 5.214570060974902
- 5.214570060974902
firmly_held_below: 0.5098149594246546
slipped_above: 0.5286606106910552
source: sim calibration, 50 samples, seed 0, nominal cup preset with viscous_friction_s_per_m
  x 0.25 (tic_experiment.band)
created: '2026-12-24T21:26:56+00:00'
