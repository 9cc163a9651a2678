# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: cup
force_scale:
- 4.482972025521981
- 4.482972025521981
- 4.482972025521981
firmly_held_below: 0.43947864636296075
slipped_above: 0.5931478301950294
source: sim calibration, 100 samples, seed 0, nominal cup preset with fsr_active_width_m
  x 0.648649 (tic_experiment.band)
created: '2026-12-25T07:57:39+00:00'
