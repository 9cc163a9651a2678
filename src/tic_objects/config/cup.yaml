# The coffee cup of the paper's main task (sec. V-A): one file for the simulator, the tracker and the
# experiment (tic_objects.objects). Units are in the key names; degrees where a person measures them.
format_version: 1
name: cup
description: ceramic coffee cup with some coffee, 7 cm diameter; turn it by +70 deg in the hand
physical:                         # tic_hand_driver.hand_model.SimParams fields (reasons there)
  mass_kg: 0.30                   # coffee cup with some coffee (assumed; ceramic cups 0.2-0.35 kg)
  radius_m: 0.035                 # 7 cm diameter
  friction_coefficient: 0.45      # [1] FSR's PET face on glazed ceramic: PET film static COF 0.30-0.60
                                  #   (film datasheets, ASTM D1894); assumed 0.34-0.56 (the band's range)
  palm_friction_coefficient: 0.4  # [1] mu_palm of the turning resistance (R2): printed palm on glazed
                                  #   ceramic (assumed 0.3-0.5)
  fsr_contact_offset_m: [-0.0107, 0.0107, 0.0107]   # [m] contact on each FSR at the grasp: the
                                  #   sensors sit centred on the contacts' mid-task position, as the
                                  #   markers keep the whole task in view: the walk R phi / 2 (C1) of the
                                  #   +70 deg turn is 21.4 mm, so -+R turn / 4 = -+10.7 mm
  contact_stroke: [0.35, 0.40, 0.42]   # strokes at which thumb, index, middle touch the cup
  hold_margin: 0.24               # the reset grasp closes this far beyond contact: the operator's grasp
                                  #   (protocol choice: ~20 % friction margin, 'without squeezing it')
task:                             # yaw in the task's frame, paper sec. V-A: 0 -> 70 deg, +-5 deg
  start_yaw_deg: 0.0
  goal_yaw_deg: 70.0
  tolerance_deg: 5.0
slip_calibration_file: slip_calibration_cup.yaml   # Fig. 4 (tic_experiment slip_calibration), next to this file
marker_layout:                    # two staggered rings of eight 15 mm markers (issue 24, docs/tracker.md
  dictionary: DICT_4X4_50         # 'Marker layout of the object files'): row A 10 mm above the origin at
  cylinder_radius_m: 0.035        # 0, 45, ..., 315 deg, row B 10 mm below at 22.5, 67.5, ...: a marker every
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
  distance_m: 0.25                # camera centre to the object's axis
  azimuth_deg: 35.0               # direction axis -> camera in the body frame at the grasp
