# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: cup
force_scale:
- 4.150350417766309
- 4.150350417766309
- 4.150350417766309
firmly_held_below: 0.34840729221690475
slipped_above: 0.6654592358532254
source: sim calibration, 100 samples, seed 0, nominal cup preset with viscous_friction_s_per_m
  x 2.5 (tic_experiment.band)
created: '2026-12-24T21:31:40+00:00'
