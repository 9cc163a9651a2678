"""The object files: one YAML per manipulated object, read by the simulator, the tracker's set-up and
the experiment (pure, no rclpy; the bottom of the package dependency chain).

An object file holds:
  physical:   the simulator's per-object constants (SimParams field names with their units in the name;
              every other constant of the hand stays at its SimParams default)
  task:       start and goal yaw in the task's frame and the goal's half-width (paper sec. V)
  slip_calibration_file: the slip calibration (Fig. 4) of this object, relative to the object file
  marker_layout: the markers glued on the object (MARKER_LAYOUT below: dictionary, cylinder_radius_m,
              markers [{id, side_m, azimuth_deg, height_m}]); the tracker reads the section of any file
              (its parameter marker_layout_file) with the same schema
  camera:     where the camera stands: distance_m from the object's axis and azimuth_deg, the direction
              from the axis to the camera in the object's body frame at the grasp (counter-clockwise
              seen from above, like the markers' azimuths)

    from tic_objects.objects import load_object
    cup = load_object("cup")            # or a path to any object file
    cup.goal_turn_rad, cup.slip_calibration_file, cup.marker_layout["markers"]

Every field is checked by tic_common.files against OBJECT_SCHEMA (a declarative schema: adding a field
is one line there); an error (ObjectFileError, a ValueError) names the file, the field and what to do.
Unknown keys are refused, except in `physical`, whose names SimParams checks (any finite number or list
of numbers is read here).
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

from tic_common.files import Const, Extra, FileFormatError, Integer, ListOf, Number, Section, Text, load_file, validate

OBJECT_NAMES = ("cup", "bottle")
FORMAT_VERSION = 1

_ANGLE = Number(lo=-3600.0, hi=3600.0, unit="deg")
# the marker_layout section, here and in any file the tracker reads (docs/tracker.md); the tracker checks
# what needs OpenCV (the dictionary's name, ids within it, the side against the radius) itself
MARKER_LAYOUT = Section({
    "dictionary": Text(nonempty=True, help="an OpenCV ArUco dictionary such as DICT_4X4_50"),
    "cylinder_radius_m": Number(lo=0.0, hi=1.0, unit="m"),
    "markers": ListOf(Section({
        "id": Integer(lo=0, hi=2**16),
        "side_m": Number(lo=0.001, hi=1.0, unit="m"),
        "azimuth_deg": _ANGLE,
        "height_m": Number(required=False, default=0.0, lo=-1.0, hi=1.0, unit="m"),
    }), min_len=1, max_len=1024),
})
# One object file (module docstring); SimParams' defaults fill what `physical` does not give.
OBJECT_SCHEMA = Section({
    "format_version": Const(value=FORMAT_VERSION),
    "name": Text(nonempty=True),
    "description": Text(required=False),
    "physical": Section({
        "mass_kg": Number(lo=0.0, lo_open=True, hi=100.0, unit="kg"),
        "radius_m": Number(lo=0.0, lo_open=True, hi=1.0, unit="m"),
        "friction_coefficient": Number(lo=0.0, lo_open=True, hi=10.0),
    }, extra=Extra.NUMBERS),
    "task": Section({
        "start_yaw_deg": _ANGLE,
        "goal_yaw_deg": _ANGLE,
        "tolerance_deg": Number(required=False, default=5.0, lo=0.0, lo_open=True, hi=180.0, unit="deg"),
    }),
    "slip_calibration_file": Text(nonempty=True, help="relative to the object file"),
    "marker_layout": MARKER_LAYOUT,
    "camera": Section({
        "distance_m": Number(lo=0.0, lo_open=True, hi=100.0, unit="m"),
        "azimuth_deg": _ANGLE,
    }),
})
_WHAT = "object file"
_FIX = f"give an object name {list(OBJECT_NAMES)} or an existing object file (src/tic_objects/config/cup.yaml)"


class ObjectFileError(FileFormatError):
    """An object file is unusable; the message names the file, the field and what to do."""


def config_dir() -> Path:
    """Where the object files live: this source tree's config/ (symlink install), else the package share."""
    here = Path(__file__).resolve().parent.parent / "config"
    if (here / "cup.yaml").exists():
        return here
    from ament_index_python.packages import get_package_share_directory

    return Path(get_package_share_directory("tic_objects")) / "config"


def object_file(name: str) -> Path:
    """The object file of a named object (cup, bottle)."""
    if name not in OBJECT_NAMES:
        raise ValueError(f"unknown object {name!r}; choose one of {list(OBJECT_NAMES)} or give an object file path")
    return config_dir() / f"{name}.yaml"


@dataclass(frozen=True)
class MarkerSpec:
    id: int
    side_m: float
    azimuth_deg: float
    height_m: float


@dataclass(frozen=True)
class ObjectSpec:
    """One object file, validated. Angles in radians unless the name says otherwise."""

    name: str
    path: Path
    physical: dict
    start_yaw_rad: float
    goal_yaw_rad: float
    tolerance_rad: float
    slip_calibration_file: Path
    marker_dictionary: str
    marker_cylinder_radius_m: float
    markers: tuple[MarkerSpec, ...]
    camera_distance_m: float
    camera_azimuth_rad: float
    marker_layout: dict = field(repr=False, default_factory=dict)   # the validated section, for the tracker

    @property
    def goal_turn_rad(self) -> float:
        """phi_des relative to the grasp (the tracker's yaw is relative to its reference at the grasp)."""
        return self.goal_yaw_rad - self.start_yaw_rad


def check_marker_layout(section, path, what: str = "marker layout", error=FileFormatError) -> dict:
    """The marker_layout section of ``path`` checked field by field (MARKER_LAYOUT) and for unique ids."""
    layout = validate(section, MARKER_LAYOUT, path, what, root="marker_layout", error=error)
    ids = [m["id"] for m in layout["markers"]]
    if len(set(ids)) != len(ids):
        twice = sorted({i for i in ids if ids.count(i) > 1})
        raise error(path, "marker_layout.markers", f"has duplicate ids {twice}", "give every marker its own id",
                    what)
    return layout


def load_object(name_or_path) -> ObjectSpec:
    """Read and validate an object file (a name from OBJECT_NAMES or a path); errors name the file and key."""
    path = Path(name_or_path) if (isinstance(name_or_path, Path) or str(name_or_path).endswith((".yaml", ".yml"))) \
        else object_file(str(name_or_path))
    data = load_file(path, OBJECT_SCHEMA, _WHAT, _FIX, error=ObjectFileError)

    def fail(where, problem, fix):
        raise ObjectFileError(path, where, problem, fix, _WHAT)

    task, camera = data["task"], data["camera"]
    calibration = path.parent / data["slip_calibration_file"]
    if not calibration.is_file():
        fail("slip_calibration_file", f"= {data['slip_calibration_file']!r}: {calibration} does not exist",
             "give a slip calibration file relative to the object file (tic_experiment slip_calibration writes one)")
    layout = check_marker_layout(data["marker_layout"], path, _WHAT, ObjectFileError)
    radius = layout["cylinder_radius_m"]
    if radius <= 0.0:
        fail("marker_layout.cylinder_radius_m", "= 0 (a flat marker)", "an object's markers sit on its cylinder: "
             "give its radius in m")
    if camera["distance_m"] <= radius:
        fail("camera.distance_m", f"= {camera['distance_m']} is inside the object (radius {radius} m)",
             "give the distance from the object's axis to the camera, larger than the radius")
    markers = tuple(MarkerSpec(m["id"], m["side_m"], m["azimuth_deg"], m["height_m"]) for m in layout["markers"])
    return ObjectSpec(data["name"], path, data["physical"], math.radians(task["start_yaw_deg"]),
                      math.radians(task["goal_yaw_deg"]), math.radians(task["tolerance_deg"]), calibration,
                      layout["dictionary"], radius, markers, camera["distance_m"],
                      math.radians(camera["azimuth_deg"]), layout)
