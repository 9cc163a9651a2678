# Example marker bundle for the bottle (docs/tracker.md: design, printable sheet, gluing).
# the simulated bottle, 6 cm diameter: 8 x 15 mm on a 188 mm circumference leaves 8.6 mm gaps
# (each gap >= 2 x the one-cell white quiet zone, 2.5 mm). A full ring at 45 deg: at any yaw the
# nearest marker is within 22.5 deg of the camera (single markers decode to about +-40 deg), and
# two markers are in view whenever the nearest is more than ~5 deg off axis, so the joint fit sees
# non-coplanar corners (no mirror pose).
# Tracker: --ros-args -p marker_layout_file:=<this file>; simulator: CameraParams().with_layout(...)
marker_layout:
  dictionary: DICT_4X4_50
  cylinder_radius_m: 0.03
  markers:
    - {id: 20, side_m: 0.015, azimuth_deg: 0.0, height_m: 0.0}
    - {id: 21, side_m: 0.015, azimuth_deg: 45.0, height_m: 0.0}
    - {id: 22, side_m: 0.015, azimuth_deg: 90.0, height_m: 0.0}
    - {id: 23, side_m: 0.015, azimuth_deg: 135.0, height_m: 0.0}
    - {id: 24, side_m: 0.015, azimuth_deg: 180.0, height_m: 0.0}
    - {id: 25, side_m: 0.015, azimuth_deg: 225.0, height_m: 0.0}
    - {id: 26, side_m: 0.015, azimuth_deg: 270.0, height_m: 0.0}
    - {id: 27, side_m: 0.015, azimuth_deg: 315.0, height_m: 0.0}
