# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: cup
force_scale:
- 4.974249899256291
- 4.974249899256291
- 4.974249899256291
firmly_held_below: 0.4912536676892802
slipped_above: 0.5465385220954677
source: sim calibration, 50 samples, seed 0, nominal cup preset with palm_normal_force_n
  x 0.25, pad_hysteresis_loss x 0.25 (tic_experiment.band)
created: '2026-12-25T07:48:18+00:00'
