# Example marker bundle for the cup (docs/tracker.md: design, printable sheet, gluing).
# Radius 35 mm (the simulated cup; circumference 220 mm). Two staggered rings of eight
# 15 mm markers: row A 10 mm above the object origin at azimuth 0, 45, ..., 315 deg, row B 10 mm
# below at 22.5, 67.5, ... deg. Seen from the camera there is a marker every 22.5 deg, so at any
# yaw the nearest is within 11.25 deg of the line of sight and at least two decode (single
# markers decode to about +-35-40 deg): the joint fit always sees non-coplanar corners (no mirror
# pose). White gaps: 5 mm between rows, >= 8 mm between neighbours in a row (quiet zone 2.5 mm).
# Tracker: --ros-args -p marker_layout_file:=<this file>; simulator: CameraParams().with_layout(...)
marker_layout:
  dictionary: DICT_4X4_50
  cylinder_radius_m: 0.035
  markers:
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
