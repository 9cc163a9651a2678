# Example marker bundle for the cup (docs/tracker.md: design, printable sheet, gluing).
# the simulated cup, 7 cm diameter: 8 x 15 mm on a 220 mm circumference leaves 12.5 mm gaps
# (each gap >= 2 x the one-cell white quiet zone, 2.5 mm). A full ring at 45 deg: at any yaw the
# nearest marker is within 22.5 deg of the camera (single markers decode to about +-40 deg), and
# two markers are in view whenever the nearest is more than ~5 deg off axis, so the joint fit sees
# non-coplanar corners (no mirror pose).
# Tracker: --ros-args -p marker_layout_file:=<this file>; simulator: CameraParams().with_layout(...)
marker_layout:
  dictionary: DICT_4X4_50
  cylinder_radius_m: 0.035
  markers:
    - {id: 10, side_m: 0.015, azimuth_deg: 0.0, height_m: 0.0}
    - {id: 11, side_m: 0.015, azimuth_deg: 45.0, height_m: 0.0}
    - {id: 12, side_m: 0.015, azimuth_deg: 90.0, height_m: 0.0}
    - {id: 13, side_m: 0.015, azimuth_deg: 135.0, height_m: 0.0}
    - {id: 14, side_m: 0.015, azimuth_deg: 180.0, height_m: 0.0}
    - {id: 15, side_m: 0.015, azimuth_deg: 225.0, height_m: 0.0}
    - {id: 16, side_m: 0.015, azimuth_deg: 270.0, height_m: 0.0}
    - {id: 17, side_m: 0.015, azimuth_deg: 315.0, height_m: 0.0}
