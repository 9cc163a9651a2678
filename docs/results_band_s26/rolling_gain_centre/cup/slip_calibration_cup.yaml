# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: cup
force_scale:
- 5.289559738977131
- 5.289559738977131
- 5.289559738977131
firmly_held_below: 0.47216215776751547
slipped_above: 0.5642606296455124
source: sim calibration, 50 samples, seed 0, nominal cup preset with roll_gain_rad
  x 0.75 (tic_experiment.band)
created: '2026-12-25T08:01:52+00:00'
