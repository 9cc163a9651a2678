# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: cup
force_scale:
- 6.423709288349418
- 6.423709288349418
- 6.423709288349418
firmly_held_below: 0.4505727061112428
slipped_above: 0.5835385275164322
source: sim calibration, 50 samples, seed 0, nominal cup preset with friction_coefficient
  x 0.75 (tic_experiment.band)
created: '2026-12-25T07:54:02+00:00'
