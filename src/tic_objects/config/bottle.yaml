# The plastic bottle of the paper's second task (sec. V-D): more slippery, starts at about 70 deg and must
# go to 10 deg (a turn of -60 deg relative to the grasp: index and middle close more).
format_version: 1
name: bottle
description: 0.5 l PET bottle about half full, 6 cm diameter; turn it from 70 deg to 10 deg in the hand
physical:                         # tic_hand_driver.hand_model.SimParams fields (reasons there)
  mass_kg: 0.25                   # 0.5 l PET bottle about half full (assumed)
  radius_m: 0.030                 # 6 cm diameter
  friction_coefficient: 0.32      # [1] FSR's PET face on smooth PET (the paper: 'more slippy'): the low
                                  #   end of PET film COF 0.30-0.60; assumed 0.24-0.40 (the band's range)
  palm_friction_coefficient: 0.3  # [1] mu_palm of the turning resistance (R2): printed palm on smooth
                                  #   PET, the paper's more slippery material (assumed 0.2-0.4)
  fsr_contact_offset_m: [0.0079, -0.0079, -0.0079]   # [m] contact on each FSR at the grasp: the
                                  #   sensors sit centred on the contacts' mid-task position, as the
                                  #   markers keep the whole task in view: the walk R phi / 2 (C1) of the
                                  #   -60 deg turn is 15.7 mm, so -+R turn / 4 = -+7.9 mm
  contact_stroke: [0.42, 0.46, 0.48]   # a thinner object: the fingers close further to touch it
  hold_margin: 0.28               # a firmer reset grasp for the lower friction (protocol choice, as the cup's)
task:
  start_yaw_deg: 70.0
  goal_yaw_deg: 10.0
  tolerance_deg: 5.0
slip_calibration_file: slip_calibration_bottle.yaml
marker_layout:                    # two staggered rings of eight 15 mm markers (issue 24, docs/tracker.md
  dictionary: DICT_4X4_50         # 'Marker layout of the object files'): row A 10 mm above the origin at
  cylinder_radius_m: 0.030        # 0, 45, ..., 315 deg, row B 10 mm below at 22.5, 67.5, ...: a marker every
  markers:                        # 22.5 deg; 2+ decode in 99.5-100 % of frames at 0.25 m (measured); nominal radius
    - {id: 10, side_m: 0.015, azimuth_deg: 0.0, height_m: 0.01}
    - {id: 11, side_m: 0.015, azimuth_deg: 22.5, height_m: -0.01}
    - {id: 12, side_m: 0.015, azimuth_deg: 45.0, height_m: 0.01}
    - {id: 13, side_m: 0.015, azimuth_deg: 67.5, height_m: -0.01}
    - {id: 14, side_m: 0.015, azimuth_deg: 90.0, height_m: 0.01}
    - {id: 15, side_m: 0.015, azimuth_deg: 112.5, height_m: -0.01}
    - {id: 16, side_m: 0.015, azimuth_deg: 135.0, height_m: 0.01}
    - {id: 17, side_m: 0.015, azimuth_deg: 157.5, height_m: -0.01}
    - {id: 18, side_m: 0.015, azimuth_deg: 180.0, height_m: 0.01}
    - {id: 19, side_m: 0.015, azimuth_deg: 202.5, height_m: -0.01}
    - {id: 20, side_m: 0.015, azimuth_deg: 225.0, height_m: 0.01}
    - {id: 21, side_m: 0.015, azimuth_deg: 247.5, height_m: -0.01}
    - {id: 22, side_m: 0.015, azimuth_deg: 270.0, height_m: 0.01}
    - {id: 23, side_m: 0.015, azimuth_deg: 292.5, height_m: -0.01}
    - {id: 24, side_m: 0.015, azimuth_deg: 315.0, height_m: 0.01}
    - {id: 25, side_m: 0.015, azimuth_deg: 337.5, height_m: -0.01}
camera:                           # body reference direction faces the camera half-way through the turn
  distance_m: 0.25
  azimuth_deg: -30.0
