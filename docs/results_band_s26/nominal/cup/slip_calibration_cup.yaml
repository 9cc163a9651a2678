# Slip calibration for tic_reactive (alpha_slip = exp(-||f / force_scale||^2),
# Falco et al. 2018 eq. 6). force_scale in N per finger: thumb, index, middle.
format_version: 1
object_name: cup
force_scale:
- 4.986637746045955
- 4.986637746045955
- 4.986637746045955
firmly_held_below: 0.4895153901326019
slipped_above: 0.5481794718794325
source: sim calibration, 50 samples, seed 0, nominal cup preset with the object file's
  constants (tic_experiment.band)
created: '2026-12-25T07:50:26+00:00'
