"""Marker layouts: where the printed ArUco squares sit on the cylindrical object (pure, no rclpy).

Schema (docs/tracker.md, shared with the object files of tic_objects; parsed here with the tracker's own
parser so that tic_tracker does not depend on tic_objects)::

    marker_layout:
      dictionary: DICT_4X4_50        # cv2.aruco predefined dictionary name
      cylinder_radius_m: 0.035       # radius of the surface the markers are glued on
      markers:                       # centre of each printed square on the cylinder surface
        - {id: 7, side_m: 0.015, azimuth_deg: 0.0, height_m: 0.0}

Object (body) frame B: origin on the cylinder axis at height 0, +z up along the axis, +x the body's
reference direction (azimuth 0); azimuth is counter-clockwise seen from above (right-handed about +z).

Marker frame M of one marker: origin at the square's centre on the surface, x along the surface towards
increasing azimuth (the viewer's right when facing it), y = +z (up), z = the outward surface normal.
Corner order TL, TR, BR, BL as seen facing the marker (ArUco's order).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np


@dataclass(frozen=True)
class MarkerSpec:
    marker_id: int
    side: float          # [m] black square incl. border, along the surface (arc length) and the axis
    azimuth: float       # [rad] of the centre, from the body reference direction, CCW seen from above
    height: float = 0.0  # [m] of the centre along the axis from the body origin


@dataclass(frozen=True)
class MarkerLayout:
    dictionary: str
    cylinder_radius: float            # [m]; 0 = one flat marker (no cylinder)
    markers: tuple[MarkerSpec, ...]

    def __post_init__(self):
        if not self.dictionary.startswith("DICT_") or not hasattr(cv2.aruco, self.dictionary):
            raise ValueError(f"marker_layout.dictionary = {self.dictionary!r} is not an OpenCV ArUco "
                             "dictionary; use a name such as 'DICT_4X4_50'")
        size = cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, self.dictionary)).bytesList.shape[0]
        if not self.markers:
            raise ValueError("marker_layout.markers is empty; list at least one marker")
        if not (self.cylinder_radius == 0.0 or 0.001 <= self.cylinder_radius <= 1.0):
            raise ValueError(f"marker_layout.cylinder_radius_m = {self.cylinder_radius!r} is out of range; "
                             "allowed: 0.001..1.0 m, or 0 for a single flat marker")
        if self.cylinder_radius == 0.0 and len(self.markers) > 1:
            raise ValueError("marker_layout.cylinder_radius_m = 0 (flat) allows one marker only; "
                             f"got {len(self.markers)}")
        seen = set()
        for m in self.markers:
            where = f"marker_layout marker id {m.marker_id}"
            if not 0 <= m.marker_id < size:
                raise ValueError(f"{where}: id out of range; allowed 0..{size - 1} for {self.dictionary}")
            if m.marker_id in seen:
                raise ValueError(f"{where}: listed twice; every id must be unique on the object")
            seen.add(m.marker_id)
            if not 0.001 <= m.side <= 1.0:
                raise ValueError(f"{where}: side_m = {m.side!r} is out of range; allowed 0.001..1.0 m")
            if self.cylinder_radius > 0 and m.side > math.pi * self.cylinder_radius:
                raise ValueError(f"{where}: side_m = {m.side!r} wraps more than half the cylinder "
                                 f"(radius {self.cylinder_radius} m); allowed <= pi * radius")
            if not (math.isfinite(m.azimuth) and math.isfinite(m.height) and abs(m.height) <= 1.0):
                raise ValueError(f"{where}: azimuth_deg and height_m must be finite, |height_m| <= 1 m")

    @property
    def ids(self) -> tuple[int, ...]:
        return tuple(m.marker_id for m in self.markers)

    def index(self, marker_id: int) -> int:
        return self.ids.index(marker_id)

    @classmethod
    def single(cls, dictionary: str, marker_id: int, side: float, radius: float) -> MarkerLayout:
        """The one-marker layout of the tracker's single-marker parameters (azimuth 0, height 0)."""
        return cls(dictionary, float(radius), (MarkerSpec(int(marker_id), float(side), 0.0, 0.0),))

    @classmethod
    def from_mapping(cls, section: Mapping) -> MarkerLayout:
        """Parse the ``marker_layout`` section (the schema above); ValueError names what is wrong."""
        if not isinstance(section, Mapping):
            raise ValueError(f"marker_layout must be a mapping with dictionary, cylinder_radius_m and "
                             f"markers; got {type(section).__name__}")
        missing = [k for k in ("dictionary", "cylinder_radius_m", "markers") if k not in section]
        if missing:
            raise ValueError(f"marker_layout is missing {missing}; required: dictionary, cylinder_radius_m, "
                             "markers")
        markers = section["markers"]
        if not isinstance(markers, list | tuple):
            raise ValueError("marker_layout.markers must be a list of {id, side_m, azimuth_deg, height_m}")
        specs = []
        for i, entry in enumerate(markers):
            if not isinstance(entry, Mapping) or not {"id", "side_m", "azimuth_deg"} <= set(entry):
                raise ValueError(f"marker_layout.markers[{i}] = {entry!r} needs id, side_m, azimuth_deg "
                                 "(and optionally height_m)")
            unknown = set(entry) - {"id", "side_m", "azimuth_deg", "height_m"}
            if unknown:
                raise ValueError(f"marker_layout.markers[{i}] has unknown keys {sorted(unknown)}; allowed: "
                                 "id, side_m, azimuth_deg, height_m")
            try:
                specs.append(MarkerSpec(int(entry["id"]), float(entry["side_m"]),
                                        math.radians(float(entry["azimuth_deg"])),
                                        float(entry.get("height_m", 0.0))))
            except (TypeError, ValueError) as error:
                raise ValueError(f"marker_layout.markers[{i}] = {entry!r}: {error}") from None
        try:
            radius = float(section["cylinder_radius_m"])
        except (TypeError, ValueError):
            raise ValueError(f"marker_layout.cylinder_radius_m = {section['cylinder_radius_m']!r} is not "
                             "a number") from None
        return cls(str(section["dictionary"]), radius, tuple(specs))

    @classmethod
    def load(cls, path: str | Path) -> MarkerLayout:
        """Read a YAML file with a top-level ``marker_layout`` key (e.g. an object file)."""
        import yaml

        path = Path(path)
        try:
            document = yaml.safe_load(path.read_text())
        except OSError as error:
            raise ValueError(f"marker_layout_file {str(path)!r} cannot be read: {error.strerror}") from None
        except yaml.YAMLError as error:
            raise ValueError(f"marker_layout_file {str(path)!r} is not valid YAML: {error}") from None
        if not isinstance(document, Mapping) or "marker_layout" not in document:
            raise ValueError(f"marker_layout_file {str(path)!r} has no top-level 'marker_layout' key")
        return cls.from_mapping(document["marker_layout"])

    def to_mapping(self) -> dict:
        return {"dictionary": self.dictionary, "cylinder_radius_m": self.cylinder_radius,
                "markers": [{"id": m.marker_id, "side_m": m.side, "azimuth_deg": math.degrees(m.azimuth),
                             "height_m": m.height} for m in self.markers]}

    # ------------------------------------------------------------------ geometry
    def marker_frame(self, index: int) -> tuple[np.ndarray, np.ndarray]:
        """(R_BM 3x3, c_B 3): marker frame M of marker ``index`` in the body frame B."""
        m = self.markers[index]
        ca, sa = math.cos(m.azimuth), math.sin(m.azimuth)
        rotation = np.array([[-sa, 0.0, ca], [ca, 0.0, sa], [0.0, 1.0, 0.0]])  # columns: tangent, up, normal
        centre = np.array([self.cylinder_radius * ca, self.cylinder_radius * sa, m.height])
        return rotation, centre

    def corners_body(self, index: int) -> np.ndarray:
        """(4, 3) corners TL, TR, BR, BL of marker ``index`` in the body frame, on the bent surface.

        Arc length side/2 from the centre is the azimuth offset beta = side / (2R); each corner lies on
        the cylinder at azimuth +-beta from the centre and height +-side/2. Radius 0: the flat square in
        the tangent plane at the centre.
        """
        m = self.markers[index]
        half = m.side / 2.0
        if self.cylinder_radius <= 0:
            rotation, centre = self.marker_frame(index)
            local = np.array([[-half, half, 0.0], [half, half, 0.0], [half, -half, 0.0], [-half, -half, 0.0]])
            return centre + local @ rotation.T
        beta = half / self.cylinder_radius
        points = []
        for d_az, dz in ((-beta, half), (beta, half), (beta, -half), (-beta, -half)):
            a = m.azimuth + d_az
            points.append([self.cylinder_radius * math.cos(a), self.cylinder_radius * math.sin(a),
                           m.height + dz])
        return np.array(points)

