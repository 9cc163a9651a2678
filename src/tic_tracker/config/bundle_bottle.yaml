# Example marker bundle for the bottle (docs/tracker.md: design, printable sheet, gluing).
# Radius 30 mm (the simulated bottle; circumference 188 mm). Two staggered rings of eight
# 15 mm markers: row A 10 mm above the object origin at azimuth 0, 45, ..., 315 deg, row B 10 mm
# below at 22.5, 67.5, ... deg. Seen from the camera there is a marker every 22.5 deg, so at any
# yaw the nearest is within 11.25 deg of the line of sight and at least two decode (single
# markers decode to about +-35-40 deg): the joint fit always sees non-coplanar corners (no mirror
# pose). White gaps: 5 mm between rows, >= 8 mm between neighbours in a row (quiet zone 2.5 mm).
# Tracker: --ros-args -p marker_layout_file:=<this file>; simulator: CameraParams().with_layout(...)
marker_layout:
  dictionary: DICT_4X4_50
  cylinder_radius_m: 0.03
  markers:
    - {id: 30, side_m: 0.015, azimuth_deg: 0.0, height_m: 0.01}
    - {id: 31, side_m: 0.015, azimuth_deg: 22.5, height_m: -0.01}
    - {id: 32, side_m: 0.015, azimuth_deg: 45.0, height_m: 0.01}
    - {id: 33, side_m: 0.015, azimuth_deg: 67.5, height_m: -0.01}
    - {id: 34, side_m: 0.015, azimuth_deg: 90.0, height_m: 0.01}
    - {id: 35, side_m: 0.015, azimuth_deg: 112.5, height_m: -0.01}
    - {id: 36, side_m: 0.015, azimuth_deg: 135.0, height_m: 0.01}
    - {id: 37, side_m: 0.015, azimuth_deg: 157.5, height_m: -0.01}
    - {id: 38, side_m: 0.015, azimuth_deg: 180.0, height_m: 0.01}
    - {id: 39, side_m: 0.015, azimuth_deg: 202.5, height_m: -0.01}
    - {id: 40, side_m: 0.015, azimuth_deg: 225.0, height_m: 0.01}
    - {id: 41, side_m: 0.015, azimuth_deg: 247.5, height_m: -0.01}
    - {id: 42, side_m: 0.015, azimuth_deg: 270.0, height_m: 0.01}
    - {id: 43, side_m: 0.015, azimuth_deg: 292.5, height_m: -0.01}
    - {id: 44, side_m: 0.015, azimuth_deg: 315.0, height_m: 0.01}
    - {id: 45, side_m: 0.015, azimuth_deg: 337.5, height_m: -0.01}
