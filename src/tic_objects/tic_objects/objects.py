"""The object files: one YAML per manipulated object, read by the simulator, the tracker's set-up and
the experiment (pure, no rclpy; the bottom of the package dependency chain).

An object file holds:
  physical:   the simulator's per-object constants (SimParams field names with their units in the name;
              every other constant of the hand stays at its SimParams default)
  task:       start and goal yaw in the task's frame and the goal's half-width (paper sec. V)
  slip_calibration_file: the slip calibration (Fig. 4) of this object, relative to the object file
  marker_layout: the markers glued on the object (schema in docs/contracts: dictionary,
              cylinder_radius_m, markers [{id, side_m, azimuth_deg, height_m}]); the tracker parses this
              section itself (its parameter marker_layout_file), so it does not depend on this package
  camera:     where the camera stands: distance_m from the object's axis and azimuth_deg, the direction
              from the axis to the camera in the object's body frame at the grasp (counter-clockwise
              seen from above, like the markers' azimuths)

    from tic_objects.objects import load_object
    cup = load_object("cup")            # or a path to any object file
    cup.goal_turn_rad, cup.slip_calibration_file, cup.marker_layout["markers"]
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import yaml

OBJECT_NAMES = ("cup", "bottle")
FORMAT_VERSION = 1
_SECTIONS = ("format_version", "name", "description", "physical", "task", "slip_calibration_file",
             "marker_layout", "camera")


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
    marker_layout: dict = field(repr=False, default_factory=dict)   # the raw section, for the tracker

    @property
    def goal_turn_rad(self) -> float:
        """phi_des relative to the grasp (the tracker's yaw is relative to its reference at the grasp)."""
        return self.goal_yaw_rad - self.start_yaw_rad


def _need(mapping: dict, key: str, where: str, path: Path):
    if not isinstance(mapping, dict) or key not in mapping:
        raise ValueError(f"{path}: {where} needs the key {key!r}")
    return mapping[key]


def _number(value, what: str, path: Path, positive: bool = False) -> float:
    try:
        number = float(value)
    except (TypeError, ValueError):
        raise ValueError(f"{path}: {what} = {value!r} is not a number") from None
    if not math.isfinite(number) or (positive and number <= 0.0):
        raise ValueError(f"{path}: {what} = {value!r} must be a finite{' positive' if positive else ''} number")
    return number


def load_object(name_or_path) -> ObjectSpec:
    """Read and validate an object file (a name from OBJECT_NAMES or a path); errors name the file and key."""
    path = Path(name_or_path) if (isinstance(name_or_path, Path) or str(name_or_path).endswith(".yaml")) \
        else object_file(str(name_or_path))
    if not path.is_file():
        raise ValueError(f"object file {path} does not exist")
    data = yaml.safe_load(path.read_text())
    if not isinstance(data, dict):
        raise ValueError(f"{path}: an object file is a YAML mapping with the sections {list(_SECTIONS)}")
    unknown = sorted(set(data) - set(_SECTIONS))
    if unknown:
        raise ValueError(f"{path}: unknown sections {unknown}; allowed: {list(_SECTIONS)}")
    if data.get("format_version") != FORMAT_VERSION:
        raise ValueError(f"{path}: format_version {data.get('format_version')!r}, this code reads {FORMAT_VERSION}")
    name = str(_need(data, "name", "the file", path))
    physical = dict(_need(data, "physical", "the file", path) or {})
    task = _need(data, "task", "the file", path)
    start = math.radians(_number(_need(task, "start_yaw_deg", "task", path), "task.start_yaw_deg", path))
    goal = math.radians(_number(_need(task, "goal_yaw_deg", "task", path), "task.goal_yaw_deg", path))
    tolerance = math.radians(_number(task.get("tolerance_deg", 5.0), "task.tolerance_deg", path, positive=True))
    calibration = path.parent / str(_need(data, "slip_calibration_file", "the file", path))
    if not calibration.is_file():
        raise ValueError(f"{path}: slip_calibration_file {calibration} does not exist")
    layout = _need(data, "marker_layout", "the file", path)
    dictionary = str(_need(layout, "dictionary", "marker_layout", path))
    radius = _number(_need(layout, "cylinder_radius_m", "marker_layout", path), "marker_layout.cylinder_radius_m",
                     path, positive=True)
    markers = []
    for i, m in enumerate(_need(layout, "markers", "marker_layout", path) or []):
        where = f"marker_layout.markers[{i}]"
        markers.append(MarkerSpec(int(_need(m, "id", where, path)),
                                  _number(_need(m, "side_m", where, path), where + ".side_m", path, positive=True),
                                  _number(_need(m, "azimuth_deg", where, path), where + ".azimuth_deg", path),
                                  _number(m.get("height_m", 0.0), where + ".height_m", path)))
    if not markers:
        raise ValueError(f"{path}: marker_layout.markers is empty: the tracker needs at least one marker")
    ids = [m.id for m in markers]
    if len(set(ids)) != len(ids):
        twice = sorted({i for i in ids if ids.count(i) > 1})
        raise ValueError(f"{path}: marker_layout.markers has duplicate ids {twice}")
    camera = _need(data, "camera", "the file", path)
    distance = _number(_need(camera, "distance_m", "camera", path), "camera.distance_m", path, positive=True)
    if distance <= radius:
        raise ValueError(f"{path}: camera.distance_m {distance} must exceed the object's radius {radius}")
    azimuth = math.radians(_number(_need(camera, "azimuth_deg", "camera", path), "camera.azimuth_deg", path))
    return ObjectSpec(name, path, physical, start, goal, tolerance, calibration, dictionary, radius, tuple(markers),
                      distance, azimuth, dict(layout))
