# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: cup
force_scale:
- 4.799814242102335
- 4.799814242102335
- 4.799814242102335
firmly_held_below: 0.4668901337338377
slipped_above: 0.5690408799368686
source: sim calibration, 50 samples, seed 0, nominal cup preset with actuator_speed_per_s
  x 0.75 (tic_experiment.band)
created: '2026-12-25T08:04:05+00:00'
