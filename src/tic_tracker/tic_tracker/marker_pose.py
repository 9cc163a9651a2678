"""Object yaw and height from ArUco markers glued on the side of a cylindrical object.

Pure module (no rclpy): the tracker node feeds it grey images and CameraInfo intrinsics.

The object carries one marker or a bundle of several (``tic_tracker.marker_layout``: ids, sides,
azimuths and heights on a cylinder of known radius). Everything is estimated as ONE rigid pose of the
object's body frame B (origin on the axis, z up the axis) in the camera frame. Pipeline of
``MarkerTracker.process``:

1. ``cv2.aruco.ArucoDetector`` finds the layout's ids (sub-pixel corners). An id seen more than once
   (a reflection, a spare print) is rejected: none of its copies is used, the frame says so
   (``duplicate_ids``), never one copy picked at random.
2. Starts: ``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)`` gives the two poses (the IPPE two-fold
   ambiguity, a mirror of the tilt about the line of sight) of every visible marker, each turned into a
   body pose through the marker's known place on the cylinder.
3. Joint fit: each distinct start is refined (``solvePnPRefineLM``, Levenberg-Marquardt) over ALL visible
   corners with their true 3-D positions on the bent surface. Corners of different markers are not
   coplanar, so with two markers in view the mirror pose no longer fits. The fit's Gauss-Newton
   covariance sigma^2 (J^T J)^-1 gives yaw_std.
4. Disambiguation, in units of the corner noise: every surviving pose is scored
   S = SSR / sigma^2 (the residual's chi^2; sigma = max(corner_noise_px, the best fit's residual per
   degree of freedom)) plus the chi^2 of its axis against the reference's (a held object keeps its
   axis: direction and lateral place; the mirror of a single marker puts the axis 2 R sin(alpha) to
   the side, alpha the marker's angle off the line of sight). When noise merges the two IPPE minima of
   a single marker, the mirror of the found pose is scored explicitly. Poses with different yaws within
   ``decision_chi2`` of the best make the frame ``ambiguous``: its yaw_std is widened to reach every
   such yaw. Only then does the bounded-rate predictor (rate clamped to ``max_turn_rate``) pick which
   one to report; it never hides an ambiguity, so a wrong pick cannot feed itself (the old lock-in).
5. Reference: the first detection after start or ``rezero``. A bundle waits up to ``reference_wait``
   for a first frame that its mirror cannot explain (``REFERENCE_PENDING`` meanwhile). If the
   reference's poses still cannot be told apart, all of them are kept as reference branches; frames
   whose own pose is settled add to each branch the chi^2 by which it explains them worse, and a
   branch ``decision_chi2`` behind is dropped. A mirror pose is never adopted as the reference; a mirror
   within 3 sigma of the yaw is merged into the reference's variance instead.
6. Yaw: rotation about the reference's axis from the reference body x axis to the current one, through a
   constant-rate Kalman filter (``yaw_filter_accel``; 0 = per-frame) whose state includes the
   reference's own error, so that later frames refine the reference instead of inheriting its error
   (a 4-sigma innovation restarts the motion, never the reference). Output yaw = yaw_at_reference +
   that, unwrapped. Height: the body origin's displacement along the reference axis (the origin is on
   the axis, so turning does not move it).
"""

from __future__ import annotations

import dataclasses
import enum
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
from scipy.linalg import cho_factor, cho_solve

from tic_tracker.marker_layout import MarkerLayout


class DetectionStatus(enum.Enum):
    """Outcome of processing one frame."""

    DETECTED = "detected"
    NOT_FOUND = "not_found"                    # no id of the layout in view (occluded, grazing, absent)
    NO_CAMERA_INFO = "no_camera_info"          # intrinsics not received yet: no pose from zero intrinsics
    SIZE_MISMATCH = "size_mismatch"            # image size differs from the CameraInfo's
    POSE_REJECTED = "pose_rejected"            # found, but no pose fits the corners within tolerance
    DUPLICATE_ID = "duplicate_id"              # only ids seen more than once were in view: all rejected
    REFERENCE_PENDING = "reference_pending"    # seen, but its pose and mirror fit alike: no reference yet


@dataclass(frozen=True)
class TrackerConfig:
    marker_dictionary: str = "DICT_4X4_50"     # OpenCV predefined dictionary name (single marker)
    marker_id: int = 7                         # id of the object's marker (single marker)
    marker_side: float = 0.015                 # [m] black square incl. border, along the surface (single)
    cylinder_radius: float = 0.035             # [m] radius of the surface the marker is glued on; 0 = flat
    layout: MarkerLayout | None = None         # a bundle; when given it replaces the four fields above
    corner_noise_px: float = 0.15              # [px] floor of the corner noise sigma (yaw_std, decisions)
    decision_chi2: float = 9.0                 # [1] score gap (chi^2, corner-noise units) for a pose to win
    history_timeout: float = 1.0               # [s] past confident frames feed the turn-rate predictor
    reference_wait: float = 0.5                # [s] a bundle waits this long for an unambiguous first frame
    yaw_filter_accel: float = 1.0              # [rad/s^1.5] white-acceleration density of the yaw filter; 0 = off
    max_turn_rate: float = 3.0                 # [rad/s] fastest plausible object turn (predictor's limit)
    axis_motion_m: float = 0.002               # [m] lateral axis motion allowed vs the reference (hand give)
    axis_motion_rad: float = 0.05              # [rad] axis tilt allowed vs the reference
    yaw_at_reference: float = 0.0              # [rad] yaw reported at the reference detection
    max_reprojection_error_px: float = 2.5     # [px] RMS corner error above which a pose is rejected

    def __post_init__(self):
        if not hasattr(cv2.aruco, self.marker_dictionary) or not self.marker_dictionary.startswith("DICT_"):
            raise ValueError(f"marker_dictionary = {self.marker_dictionary!r} is not an OpenCV ArUco "
                             "dictionary; use a name such as 'DICT_4X4_50'")
        size = _dictionary(self.marker_dictionary).bytesList.shape[0]
        checks = [
            ("marker_id", 0 <= self.marker_id < size, f"0..{size - 1} for {self.marker_dictionary}"),
            ("marker_side", 0.001 <= self.marker_side <= 1.0, "0.001..1.0 m"),
            ("cylinder_radius", self.cylinder_radius == 0.0 or
             self.cylinder_radius >= self.marker_side / math.pi, ">= marker_side/pi m, or 0 for a flat marker"),
            ("corner_noise_px", 0.01 <= self.corner_noise_px <= 10.0, "0.01..10 px"),
            ("decision_chi2", 1.0 <= self.decision_chi2 <= 1000.0, "1..1000"),
            ("history_timeout", 0.0 <= self.history_timeout <= 60.0, "0..60 s"),
            ("reference_wait", 0.0 <= self.reference_wait <= 60.0, "0..60 s"),
            ("max_turn_rate", 0.1 <= self.max_turn_rate <= 100.0, "0.1..100 rad/s"),
            ("yaw_filter_accel", 0.0 <= self.yaw_filter_accel <= 1000.0, "0 (off) or up to 1000 rad/s^1.5"),
            ("axis_motion_m", 0.0001 <= self.axis_motion_m <= 0.1, "0.0001..0.1 m"),
            ("axis_motion_rad", 0.001 <= self.axis_motion_rad <= 1.0, "0.001..1 rad"),
            ("yaw_at_reference", -math.pi <= self.yaw_at_reference <= math.pi, "-pi..pi rad"),
            ("max_reprojection_error_px", 0.1 <= self.max_reprojection_error_px <= 50.0, "0.1..50 px"),
        ]
        for name, ok, allowed in checks:
            if not ok:
                raise ValueError(f"{name} = {getattr(self, name)!r} is out of range; allowed: {allowed}")
        if self.layout is not None and not isinstance(self.layout, MarkerLayout):
            raise ValueError(f"layout must be a MarkerLayout, got {type(self.layout).__name__}")

    @property
    def marker_layout(self) -> MarkerLayout:
        """The layout in use: ``layout``, or the single marker of the four single-marker fields."""
        if self.layout is not None:
            return self.layout
        return MarkerLayout.single(self.marker_dictionary, self.marker_id, self.marker_side,
                                   self.cylinder_radius)

    def replace(self, **changes) -> TrackerConfig:
        return dataclasses.replace(self, **changes)


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics and distortion from a CameraInfo (k row-major 3x3, d, image size)."""

    k: np.ndarray
    d: np.ndarray
    width: int = 0
    height: int = 0

    @classmethod
    def from_camera_info(cls, k, d, width: int = 0, height: int = 0,
                         distortion_model: str = "plumb_bob") -> CameraIntrinsics:
        """Validate CameraInfo fields; raises ValueError naming what is wrong."""
        k = np.asarray(k, dtype=float)
        if k.size != 9 or not np.all(np.isfinite(k)):
            raise ValueError(f"CameraInfo.k must hold 9 finite numbers, got {k.tolist()}")
        k = k.reshape(3, 3)
        if k[0, 0] <= 0 or k[1, 1] <= 0 or k[2, 2] != 1.0:
            raise ValueError(f"CameraInfo.k has fx={k[0, 0]}, fy={k[1, 1]}, k[8]={k[2, 2]}: the camera is "
                             "not calibrated (need fx, fy > 0 and k[8] = 1); publish a calibrated CameraInfo")
        d = np.asarray(d, dtype=float).ravel()
        if not np.all(np.isfinite(d)):
            raise ValueError(f"CameraInfo.d must be finite, got {d.tolist()}")
        if distortion_model in ("plumb_bob", "rational_polynomial"):
            if d.size not in (0, 4, 5, 8, 12, 14):
                raise ValueError(f"CameraInfo.d has {d.size} coefficients; {distortion_model} needs 5 (or 8)")
        elif distortion_model in ("", "none") and not np.any(d):
            d = np.zeros(0)
        else:
            raise ValueError(f"CameraInfo.distortion_model {distortion_model!r} is not supported; "
                             "use plumb_bob or rational_polynomial")
        return cls(k=k, d=d, width=int(width), height=int(height))


@dataclass(frozen=True)
class MarkerObservation:
    """Result of one frame. yaw/height are NaN unless detected: never a stale value presented as new."""

    status: DetectionStatus
    stamp: float
    marker_id: int                         # the layout's first id (the object's primary marker)
    yaw: float = math.nan                  # [rad] relative to the reference, plus yaw_at_reference, unwrapped
    yaw_std: float = math.nan              # [rad] one sigma; covers every pose still possible when ambiguous
    height: float = math.nan               # [m] along the cylinder axis relative to the reference (up > 0)
    quality: float = 0.0                   # [1] in [0, 1]; halved when ambiguous
    rotation: np.ndarray | None = field(default=None, repr=False)   # 3x3 primary marker frame, camera frame
    translation: np.ndarray | None = field(default=None, repr=False)  # [m] primary marker centre, camera frame
    reprojection_error_px: float = math.nan  # RMS over all corners used
    ambiguous: bool = False                # poses with different yaws explain the frame within decision_chi2
    is_reference: bool = False             # this detection became the yaw / height reference
    reference_resolved: bool = False       # the reference's pose is decided (no mirror branch left)
    corners: np.ndarray | None = field(default=None, repr=False)  # (4, 2) corners of the first marker used [px]
    marker_ids: tuple[int, ...] = ()       # ids whose corners entered the fit
    duplicate_ids: tuple[int, ...] = ()    # layout ids seen more than once: rejected
    body_rotation: np.ndarray | None = field(default=None, repr=False)     # 3x3 body frame in camera frame
    body_translation: np.ndarray | None = field(default=None, repr=False)  # [m] body origin (on the axis)

    @property
    def detected(self) -> bool:
        return self.status is DetectionStatus.DETECTED


@dataclass
class _Pose:
    """One refined body pose with its fit statistics and the covariances the decisions need."""

    rvec: np.ndarray
    tvec: np.ndarray
    ssr: float                 # [px^2] sum of squared corner residuals
    n_corners: int
    rotation: np.ndarray = field(init=False)
    cov: np.ndarray | None = None        # 6x6 covariance of (rvec, tvec), sigma^2 (J^T J)^-1
    axis_cov: np.ndarray | None = None   # 3x3 covariance of the axis direction
    score: float = 0.0                   # SSR / sigma^2

    def __post_init__(self):
        self.rotation = cv2.Rodrigues(self.rvec)[0]

    @property
    def axis(self) -> np.ndarray:
        return self.rotation[:, 2]

    @property
    def rms(self) -> float:
        return math.sqrt(self.ssr / self.n_corners)


class _YawFilter:
    """Constant-turn-rate Kalman filter of the yaw relative to ONE reference branch, with the reference
    itself as a state (a fixed-point smoother by state augmentation).

    State x = (psi, omega, psi0): psi = true yaw minus the reference frame's MEASURED yaw, omega its rate,
    psi0 = psi at the reference frame = minus the reference's own measurement error. Each frame measures
    psi with that frame's noise only; the output psi - psi0 is the yaw relative to the true reference.
    Because the reference's error is a state, later frames refine it (a straight turn pins the intercept)
    instead of it offsetting every later yaw. The rate is clamped to the plausible turn rate.
    """

    def __init__(self, ref_var: float, stamp: float, max_rate: float):
        self.max_rate = max_rate
        self.x = np.zeros(3)
        self.P = np.array([[ref_var, 0.0, ref_var], [0.0, max_rate ** 2, 0.0], [ref_var, 0.0, ref_var]])
        self.stamp = stamp

    def predict(self, stamp: float, q: float) -> None:
        dt = stamp - self.stamp
        f = np.array([[1.0, dt, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]])
        self.x = f @ self.x
        self.P = f @ self.P @ f.T
        self.P[:2, :2] += q * np.array([[dt ** 3 / 3.0, dt ** 2 / 2.0], [dt ** 2 / 2.0, dt]])
        self.stamp = stamp

    def innovation_chi2(self, z: float, r: float) -> float:
        return (z - self.x[0]) ** 2 / (self.P[0, 0] + r)

    def update(self, z: float, r: float) -> None:
        gain = self.P[:, 0] / (self.P[0, 0] + r)
        self.x = self.x + gain * (z - self.x[0])
        self.P = self.P - np.outer(gain, self.P[0, :])
        self.x[1] = min(max(self.x[1], -self.max_rate), self.max_rate)

    def restart(self, z: float, r: float, stamp: float) -> None:
        """Forget the motion (a jump the model did not predict, a long gap); keep what is known of psi0."""
        self.x[:2] = (z, 0.0)
        p00 = self.P[2, 2]
        self.P = np.array([[r, 0.0, 0.0], [0.0, self.max_rate ** 2, 0.0], [0.0, 0.0, p00]])
        self.stamp = stamp

    @property
    def relative(self) -> tuple[float, float]:
        """(yaw relative to the true reference, its variance)."""
        p = self.P
        return float(self.x[0] - self.x[2]), float(p[0, 0] + p[2, 2] - 2.0 * p[0, 2])


@dataclass
class _Branch:
    """A reference hypothesis: the pose at the reference frame, and its own yaw variance."""

    pose: _Pose
    score: float               # its chi^2 excess over the best pose of the reference frame
    yaw_var: float
    filter: _YawFilter | None = None


_REFINE_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 12, 1e-10)
_FAR_START_PX = 10.0   # [px] RMS over all corners beyond which a bundle's start is not refined


def _dictionary(name: str):
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product (np.cross costs ~10x more for single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _finite(*arrays: np.ndarray) -> bool:
    """All entries finite: a sum is NaN or infinite as soon as one entry is (one call per array)."""
    return all(math.isfinite(float(np.add.reduce(np.ravel(a)))) for a in arrays)


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle [rad] of the rotation a^T b."""
    c = (float(np.trace(a.T @ b)) - 1.0) / 2.0
    return math.acos(min(max(c, -1.0), 1.0))


def _relative_yaw(ref_rotation: np.ndarray, rotation: np.ndarray) -> float:
    """Turn about the reference body's z from its x axis to the current body x axis (projected)."""
    v = ref_rotation.T @ rotation[:, 0]
    return math.atan2(float(v[1]), float(v[0]))


class MarkerTracker:
    """Stateful yaw / height tracker of one object (one marker or a bundle). Not thread-safe."""

    def __init__(self, config: TrackerConfig | None = None):
        self.config = config or TrackerConfig()
        self.layout = self.config.marker_layout
        params = cv2.aruco.DetectorParameters()
        # Sub-pixel corners: the yaw comes from the corners' foreshortening, a fraction of a pixel matters.
        params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
        # OpenCV caps the window at relativeCornerRefinmentWinSize x the marker's cell size; its default
        # 0.3 leaves a 1-2 px window on a 3-6 px cell (15 mm at 0.25-0.5 m), which biased the corners by
        # several tenths of a pixel and the far yaw by 5-10 deg on the ray-cast renderer. One cell, at
        # most 6 px: median error 3.1 -> 0.8 deg for the ring at 0.5 m (docs/tracker.md).
        params.cornerRefinementWinSize = 6
        params.relativeCornerRefinmentWinSize = 1.0
        self._detector = cv2.aruco.ArucoDetector(_dictionary(self.layout.dictionary), params)
        self._index = {m.marker_id: i for i, m in enumerate(self.layout.markers)}
        self._corners_body = [self.layout.corners_body(i) for i in range(len(self.layout.markers))]
        self._frames = [self.layout.marker_frame(i) for i in range(len(self.layout.markers))]
        # IPPE_SQUARE's required corner layout: top-left, top-right, bottom-right, bottom-left, z = 0.
        self._squares = []
        for m in self.layout.markers:
            half = m.side / 2.0
            self._squares.append(np.array([[-half, half, 0.0], [half, half, 0.0],
                                           [half, -half, 0.0], [-half, -half, 0.0]]))
        self._intrinsics: CameraIntrinsics | None = None
        self._branches: list[_Branch] = []            # reference hypotheses; one when resolved
        self._pending_since: float | None = None      # first unsettled frame while waiting for a reference
        self._last_yaw: float | None = None           # last output yaw, for unwrapping
        self._history: list[tuple[float, float]] = []  # (stamp, yaw) of the last confident frames

    # ------------------------------------------------------------------ configuration
    @staticmethod
    def bent_corners(side: float, radius: float) -> np.ndarray:
        """Corners TL, TR, BR, BL of a square wrapped on a cylinder, in the marker-centre frame.

        Arc length side/2 from the centre is the angle beta = side / (2R); the corner lies at
        x = R sin(beta) along the tangent and z = -R (1 - cos beta) behind the tangent plane.
        radius 0 gives the flat square.
        """
        half = side / 2.0
        if radius <= 0:
            x, z = half, 0.0
        else:
            beta = half / radius
            x, z = radius * math.sin(beta), -radius * (1.0 - math.cos(beta))
        return np.array([[-x, half, z], [x, half, z], [x, -half, z], [-x, -half, z]])

    def set_intrinsics(self, intrinsics: CameraIntrinsics) -> None:
        self._intrinsics = intrinsics

    @property
    def has_intrinsics(self) -> bool:
        return self._intrinsics is not None

    @property
    def has_reference(self) -> bool:
        return bool(self._branches)

    @property
    def reference_resolved(self) -> bool:
        return len(self._branches) == 1

    def rezero(self) -> None:
        """Forget the reference: the next detection becomes yaw_at_reference and height 0."""
        self._branches = []
        self._pending_since = None
        self._last_yaw = None
        self._history.clear()

    # ------------------------------------------------------------------ per frame
    def process(self, grey: np.ndarray, stamp: float) -> MarkerObservation:
        """Detect and estimate from one 8-bit grey image taken at ``stamp`` [s]."""
        miss = dict(stamp=stamp, marker_id=self.layout.markers[0].marker_id)
        if self._intrinsics is None:
            return MarkerObservation(DetectionStatus.NO_CAMERA_INFO, **miss)
        if grey.ndim != 2 or grey.dtype != np.uint8:
            raise ValueError(f"process needs a 2-D uint8 grey image, got shape {grey.shape} dtype {grey.dtype}")
        intr = self._intrinsics
        if intr.width and intr.height and grey.shape != (intr.height, intr.width):
            return MarkerObservation(DetectionStatus.SIZE_MISMATCH, **miss)
        detections, duplicates = self._find_markers(grey)
        if not detections:
            status = DetectionStatus.DUPLICATE_ID if duplicates else DetectionStatus.NOT_FOUND
            return MarkerObservation(status, duplicate_ids=duplicates, **miss)
        return self.process_detections(detections, stamp, duplicates)

    def process_corners(self, corners: np.ndarray, stamp: float) -> MarkerObservation:
        """Pose, yaw and height from the first layout marker's four image corners (TL, TR, BR, BL) [px].

        Tests call this with projected corners to check the geometry independently of the detector.
        """
        return self.process_detections({self.layout.markers[0].marker_id: corners}, stamp)

    def process_detections(self, detections: dict[int, np.ndarray], stamp: float,
                           duplicates: tuple[int, ...] = ()) -> MarkerObservation:
        """Pose, yaw and height from {marker id: (4, 2) corners} of layout markers seen once each."""
        c = self.config
        miss = dict(stamp=stamp, marker_id=self.layout.markers[0].marker_id, duplicate_ids=duplicates)
        if self._intrinsics is None:
            return MarkerObservation(DetectionStatus.NO_CAMERA_INFO, **miss)
        used = sorted((self._index[i], np.asarray(q, dtype=np.float64).reshape(4, 2))
                      for i, q in detections.items() if i in self._index)
        if not used:
            return MarkerObservation(DetectionStatus.NOT_FOUND, **miss)
        first_corners = used[0][1]
        poses = self._fit(used)
        # A bundle with one bad detection (a finger over a marker, a wrong corner, a false decode on the
        # far side): leave out the marker whose removal fits best, until the rest fits.
        while len(used) > 1 and (not poses or poses[0].rms > c.max_reprojection_error_px):
            trials = [(sub, self._fit(sub)) for sub in (used[:k] + used[k + 1:] for k in range(len(used)))]
            trials = [(sub, p) for sub, p in trials if p]
            if not trials:
                break
            used, poses = min(trials, key=lambda trial: trial[1][0].rms)
        first_corners = used[0][1]
        if not poses or poses[0].rms > c.max_reprojection_error_px:
            return MarkerObservation(DetectionStatus.POSE_REJECTED, corners=first_corners,
                                     reprojection_error_px=poses[0].rms if poses else math.nan, **miss)
        is_reference = not self._branches
        if is_reference:
            best = poses[0].score
            open_ = [p for p in poses if p.score - best < c.decision_chi2 and
                     abs(_relative_yaw(poses[0].rotation, p.rotation)) >= 3.0 * math.sqrt(self._own_yaw_var(poses[0]))]
            # Only a bundle can expect another marker to settle the pose soon; one marker waits for nothing.
            wait = c.reference_wait if len(self.layout.markers) > 1 else 0.0
            if open_ and wait > 0 and (self._pending_since is None or stamp - self._pending_since < wait):
                # The first frame fits its mirror as well (a single marker near the frontal view, or far):
                # wait a little for a frame that settles the pose (the object turns, another marker comes
                # into view) rather than start from a reference that may be the mirror.
                if self._pending_since is None:
                    self._pending_since = stamp
                return MarkerObservation(DetectionStatus.REFERENCE_PENDING, corners=first_corners,
                                         reprojection_error_px=poses[0].rms, **miss)
            self._pending_since = None
            self._branches = []
            for p in poses:
                if p.score - best >= c.decision_chi2:
                    continue
                var = self._own_yaw_var(p)
                if self._branches:
                    # A mirror whose yaw about the reference axis differs by less than 3 sigma (the
                    # near-frontal view, where the mirror is almost the pose itself) is no second
                    # hypothesis: it widens the one reference's uncertainty instead. Kept apart, it
                    # could never be ruled out (same axis, same place) and would flag every frame.
                    first = self._branches[0]
                    gap = abs(_relative_yaw(first.pose.rotation, p.rotation))
                    if gap < 3.0 * math.sqrt(first.yaw_var):
                        first.yaw_var = max(first.yaw_var, gap * gap)
                        continue
                self._branches.append(_Branch(p, p.score - best, var))
            for branch in self._branches:
                branch.filter = _YawFilter(branch.yaw_var, stamp, c.max_turn_rate)
        if is_reference:
            # Every branch reads yaw_at_reference at its own frame by definition.
            chosen_branch, chosen = self._branches[0], poses[0]
            yaw_rel, yaw_var, gap, ambiguous = 0.0, chosen_branch.yaw_var, 0.0, False
        else:
            chosen_branch, chosen, z, z_var, rivals, ambiguous = self._decide(poses, stamp)
            rival_gap = max((abs(_wrap(r - z)) for r in rivals), default=0.0) if ambiguous else 0.0
            yaw_rel, yaw_var = self._filtered(chosen_branch, z, z_var, stamp, ambiguous, rival_gap)
            # Ambiguous: the uncertainty reaches every yaw the image still allows.
            gap = max((abs(_wrap(r - yaw_rel)) for r in rivals + [z]), default=0.0) if ambiguous else 0.0
        ref = chosen_branch.pose
        raw = c.yaw_at_reference + yaw_rel
        yaw = raw if self._last_yaw is None else self._last_yaw + _wrap(raw - self._last_yaw)
        self._last_yaw = yaw
        if not ambiguous:
            self._history.append((stamp, yaw))
            del self._history[:-2]
        yaw_var += gap * gap
        height = float((chosen.tvec - ref.tvec) @ ref.axis)

        r_bm, c_b = self._frames[0]
        rotation = chosen.rotation @ r_bm
        translation = chosen.tvec + chosen.rotation @ c_b
        # Quality: corner fit (1 at a perfect fit, 0.61 at 1 px RMS) times the cosine of the best viewing
        # angle of a used marker (foreshortening), halved when the mirror pose could not be ruled out.
        view = 0.0
        for index, _ in used:
            r_m, c_m = self._frames[index]
            centre = chosen.tvec + chosen.rotation @ c_m
            view = max(view, float(-(chosen.rotation @ r_m[:, 2]) @ centre) / float(np.linalg.norm(centre)))
        quality = math.exp(-0.5 * chosen.rms ** 2) * max(view, 0.0) * (0.5 if ambiguous else 1.0)
        return MarkerObservation(
            DetectionStatus.DETECTED, stamp=stamp, marker_id=self.layout.markers[0].marker_id, yaw=yaw,
            yaw_std=math.sqrt(max(yaw_var, 0.0)), height=height, quality=min(max(quality, 0.0), 1.0),
            rotation=rotation, translation=translation, reprojection_error_px=chosen.rms,
            ambiguous=ambiguous, is_reference=is_reference, reference_resolved=len(self._branches) == 1,
            corners=first_corners, marker_ids=tuple(self.layout.markers[i].marker_id for i, _ in used),
            duplicate_ids=duplicates, body_rotation=chosen.rotation, body_translation=chosen.tvec.copy())

    # ------------------------------------------------------------------ detection
    def _find_markers(self, grey: np.ndarray) -> tuple[dict[int, np.ndarray], tuple[int, ...]]:
        corners, ids, _rejected = self._detector.detectMarkers(grey)
        if ids is None:
            return {}, ()
        found: dict[int, list[np.ndarray]] = {}
        for q, i in zip(corners, ids.ravel().tolist(), strict=True):
            if i in self._index:   # other ids in view are not ours
                found.setdefault(i, []).append(q.reshape(4, 2).astype(np.float64))
        # The same id twice: which copy is on the object cannot be told from one frame; use neither.
        duplicates = tuple(sorted(i for i, copies in found.items() if len(copies) > 1))
        return {i: copies[0] for i, copies in found.items() if len(copies) == 1}, duplicates

    # ------------------------------------------------------------------ joint fit
    def _starts(self, used) -> list[tuple[np.ndarray, np.ndarray]]:
        """Body poses (R_CB, t_CB) from both IPPE poses of every visible marker."""
        intr = self._intrinsics
        starts = []
        for index, corners in used:
            ok, rvecs, tvecs, _ = cv2.solvePnPGeneric(self._squares[index], corners, intr.k, intr.d,
                                                      flags=cv2.SOLVEPNP_IPPE_SQUARE)
            if not ok or not _finite(*rvecs, *tvecs):
                # IPPE_SQUARE hits a 0/0 on exactly symmetric corners (seen on noise-free synthetic
                # corners, never on camera pixels); a 1e-4 px nudge, far below any corner noise, avoids it.
                nudge = 1e-4 * np.array([[1.0, -1.0], [-1.0, 1.0], [1.0, 1.0], [-1.0, -1.0]])
                ok, rvecs, tvecs, _ = cv2.solvePnPGeneric(self._squares[index], corners + nudge, intr.k,
                                                          intr.d, flags=cv2.SOLVEPNP_IPPE_SQUARE)
            r_bm, c_b = self._frames[index]
            for rvec, tvec in zip(rvecs if ok else [], tvecs if ok else [], strict=True):
                if not _finite(rvec, tvec):
                    continue
                r_cm = cv2.Rodrigues(rvec)[0]
                r_cb = r_cm @ r_bm.T
                t_cb = tvec.reshape(3) - r_cb @ c_b
                # The same body pose from another marker's IPPE: refine it once.
                if not any(_rotation_angle(r_cb, r) < math.radians(8.0) for r, _ in starts):
                    starts.append((r_cb, t_cb))
        return starts

    def _fit(self, used) -> list[_Pose]:
        """Distinct refined body poses over all corners of ``used``, best first, with covariances."""
        intr = self._intrinsics
        obj = np.vstack([self._corners_body[i] for i, _ in used])
        img = np.vstack([q for _, q in used])
        poses: list[_Pose] = []
        starts = []
        for r_cb, t_cb in self._starts(used):
            rvec = cv2.Rodrigues(r_cb)[0]
            tvec = t_cb.reshape(3, 1).copy()
            projected, _ = cv2.projectPoints(obj, rvec, tvec, intr.k, intr.d)
            starts.append((float(np.sum((projected.reshape(-1, 2) - img) ** 2)), rvec, tvec))
        starts.sort(key=lambda start: start[0])
        for k, (ssr0, rvec, tvec) in enumerate(starts):
            if (len(used) > 1 and ssr0 > max(_FAR_START_PX ** 2 * len(obj), 100.0 * starts[0][0])
                    and (poses or k < len(starts) - 1)):
                # A marker's mirror that misplaces the other markers' corners by tens of pixels is not a
                # second explanation of this image; refining it (the frame's main cost) only lands on the
                # pose already found.
                continue
            rvec, tvec = cv2.solvePnPRefineLM(obj, img, intr.k, intr.d, rvec, tvec, _REFINE_CRITERIA)
            if not _finite(rvec, tvec):
                continue
            pose = _Pose(rvec.ravel().copy(), tvec.ravel().copy(), 0.0, len(obj))
            if not self._physical(pose, used):
                continue   # behind the camera, or a used marker facing away: not a physical solution
            if any(_rotation_angle(pose.rotation, p.rotation) < math.radians(0.5) and
                   float(np.linalg.norm(pose.tvec - p.tvec)) < 1e-3 for p in poses):
                continue   # two starts converged to the same pose
            self._covariance(pose, obj, img)
            poses.append(pose)
        if len(poses) == 1 and len(used) == 1:
            # Near the frontal view noise can merge the two IPPE minima, and LM from both starts lands in
            # one of them, which may be the mirror. The other hypothesis is still there, as the mirror of
            # the found pose (its marker normal reflected about the line of sight); score it at its best
            # translation so that the decision sees it.
            mirror = self._mirror(poses[0], used[0][0], obj, img)
            if mirror is not None and self._physical(mirror, used):
                self._covariance(mirror, obj, img)
                poses.append(mirror)
        if not poses:
            return []
        # Corner noise in pixels: the floor, or the best fit's residual per degree of freedom if larger
        # (blur, JPEG): both the scores and yaw_std are in these units.
        dof = max(2 * len(obj) - 6, 1)
        sigma2 = max(self.config.corner_noise_px ** 2, min(p.ssr for p in poses) / dof)
        for p in poses:
            p.score = p.ssr / sigma2
            p.cov *= sigma2
            p.axis_cov *= sigma2
        return sorted(poses, key=lambda p: p.score)

    def _mirror(self, pose: _Pose, index: int, obj: np.ndarray, img: np.ndarray) -> _Pose | None:
        """The IPPE mirror of ``pose`` for marker ``index``, translation re-fitted (Gauss-Newton)."""
        intr = self._intrinsics
        r_m, c_m = self._frames[index]
        normal = pose.rotation @ r_m[:, 2]
        centre = pose.tvec + pose.rotation @ c_m
        view = -centre / float(np.linalg.norm(centre))
        axis = _cross(normal, view)
        sin_a = float(np.linalg.norm(axis))
        if sin_a < 1e-9:
            return None   # exactly frontal: the mirror is the pose itself
        angle = 2.0 * math.atan2(sin_a, float(normal @ view))
        turn = cv2.Rodrigues(axis / sin_a * angle)[0]
        rotation = turn @ pose.rotation
        # Turn about the marker centre, so that the marker stays where the image has it.
        tvec = centre - rotation @ c_m
        rvec = cv2.Rodrigues(rotation)[0].ravel()
        for _ in range(4):
            projected, jac = cv2.projectPoints(obj, rvec, tvec, intr.k, intr.d)
            residual = projected.reshape(-1) - img.reshape(-1)
            j = jac[:, 3:6]
            tvec = tvec - np.linalg.solve(j.T @ j + 1e-12 * np.eye(3), j.T @ residual)
        if not _finite(tvec):
            return None
        return _Pose(rvec, tvec, 0.0, len(obj))

    def _physical(self, pose: _Pose, used) -> bool:
        for index, _ in used:
            r_m, c_m = self._frames[index]
            centre = pose.tvec + pose.rotation @ c_m
            if centre[2] <= 0:
                return False
            if self.layout.cylinder_radius > 0 and float((pose.rotation @ r_m[:, 2]) @ centre) >= 0:
                return False
        return True

    def _covariance(self, pose: _Pose, obj: np.ndarray, img: np.ndarray) -> None:
        """SSR, (J^T J)^-1 of (rvec, tvec) and of the axis direction (unit corner noise)."""
        intr = self._intrinsics
        projected, jac = cv2.projectPoints(obj, pose.rvec, pose.tvec, intr.k, intr.d)
        residual = projected.reshape(-1) - img.reshape(-1)
        pose.ssr = float(residual @ residual)
        j = jac[:, :6]  # columns: d(u, v) / d(rvec, tvec); the rest are intrinsics
        info = j.T @ j
        # A tiny ridge keeps the factorisation defined for a degenerate (edge-on) view.
        chol = cho_factor(info + 1e-12 * np.trace(info) * np.eye(6), check_finite=False)
        pose.cov = cho_solve(chol, np.eye(6), check_finite=False)
        ja = np.zeros((3, 3))
        step = 1e-6
        for i in range(3):
            dr = np.zeros(3)
            dr[i] = step
            ja[:, i] = (cv2.Rodrigues(pose.rvec + dr)[0][:, 2] - cv2.Rodrigues(pose.rvec - dr)[0][:, 2]) / (2 * step)
        pose.axis_cov = ja @ pose.cov[:3, :3] @ ja.T

    # ------------------------------------------------------------------ decisions
    def _yaw_var(self, pose: _Pose, ref_rotation: np.ndarray) -> float:
        """var(yaw) = g^T Sigma g with g = d yaw / d rvec by central differences (yaw ignores tvec)."""
        step = 1e-6
        grad = np.zeros(3)
        for i in range(3):
            dr = np.zeros(3)
            dr[i] = step
            grad[i] = _wrap(_relative_yaw(ref_rotation, cv2.Rodrigues(pose.rvec + dr)[0])
                            - _relative_yaw(ref_rotation, cv2.Rodrigues(pose.rvec - dr)[0])) / (2 * step)
        return float(grad @ pose.cov[:3, :3] @ grad)

    def _own_yaw_var(self, pose: _Pose) -> float:
        """The reference's error about its own axis: it offsets every later yaw."""
        return self._yaw_var(pose, pose.rotation)

    def _axis_chi2(self, ref: _Pose, pose: _Pose) -> float:
        """chi^2 of the axis of ``pose`` against the reference's: direction (2 dof) and lateral place (1).

        A held object keeps its axis. Depth along the line of sight is poorly measured and slip moves
        the object along its axis, so only the place across both is compared.
        """
        c = self.config
        a = ref.axis
        u1 = _cross(a, np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
        u1 /= np.linalg.norm(u1)
        u2 = _cross(a, u1)
        basis = np.stack([u1, u2])
        e = basis @ (pose.axis - a)
        cov = basis @ (pose.axis_cov + ref.axis_cov) @ basis.T + c.axis_motion_rad ** 2 * np.eye(2)
        chi2 = float(e @ np.linalg.solve(cov, e))
        h = _cross(a, ref.tvec)
        norm = float(np.linalg.norm(h))
        if norm > 1e-9:
            h /= norm
            d = float(h @ (pose.tvec - ref.tvec))
            var = float(h @ (pose.cov[3:, 3:] + ref.cov[3:, 3:]) @ h) + c.axis_motion_m ** 2
            chi2 += d * d / var
        return chi2

    def _predicted_yaw(self, stamp: float) -> tuple[float, float] | None:
        """(yaw, allowed deviation) from the last confident frames, turn rate clamped to max_turn_rate."""
        c = self.config
        recent = [(t, y) for t, y in self._history if 0.0 <= stamp - t <= c.history_timeout]
        if not recent:
            return None
        t1, y1 = recent[-1]
        rate = 0.0
        if len(recent) == 2 and recent[1][0] > recent[0][0]:
            t0, y0 = recent[0]
            rate = min(max((y1 - y0) / (t1 - t0), -c.max_turn_rate), c.max_turn_rate)
        dt = stamp - t1
        # Anything within what the fastest plausible turn could add since the last frame is plausible.
        return y1 + rate * dt, c.max_turn_rate * dt + math.radians(2.0)

    def _decide(self, poses: list[_Pose], stamp: float):
        """(branch, pose, yaw_rel, this frame's yaw variance, rival yaws, ambiguous) for this frame.

        Ambiguity is judged on the image evidence alone (corner residuals and the held axis): poses
        with different yaws within ``decision_chi2`` of the best. The turn-rate predictor then only
        picks which of those to report; it never hides the ambiguity (a wrong pick that fed the
        predictor would lock the mirror in, the failure this replaces) and never overrides a decisive
        fit (a real jump, a re-grasp, a long gap).
        """
        c = self.config
        pairs = []   # (score, branch, pose, yaw_rel, yaw_var)
        for branch in self._branches:
            for pose in poses:
                rel = _relative_yaw(branch.pose.rotation, pose.rotation)
                var = self._yaw_var(pose, branch.pose.rotation)   # this frame's noise only
                score = branch.score + pose.score + self._axis_chi2(branch.pose, pose)
                pairs.append((score, branch, pose, rel, var))
        settled = sum(p.score - poses[0].score < c.decision_chi2 for p in poses) == 1
        if len(self._branches) > 1 and settled:
            # Evidence about the reference accumulates over frames: each frame adds to every branch how
            # much worse its best pairing explains this frame than the best branch's does. A mirror
            # reference whose axis sits a few mm aside is never decisive in one frame but is in a few.
            # Only frames whose own pose is settled count: a frame with its own mirror pairs each
            # reference branch with a matching pose and says nothing about the reference.
            best_of = {id(b): min(p[0] - b.score for p in pairs if p[1] is b) for b in self._branches}
            floor = min(best_of.values())
            for b in self._branches:
                b.score += best_of[id(b)] - floor
            pairs = [(p[0] + best_of[id(p[1])] - floor, *p[1:]) for p in pairs]
        pairs.sort(key=lambda p: p[0])
        best_score, best_branch = pairs[0][0], pairs[0][1]
        running = [p for p in pairs if p[0] - best_score < c.decision_chi2]
        if len(self._branches) > 1:
            others = [p[0] for p in pairs if p[1] is not best_branch]
            if not others or min(others) - best_score >= c.decision_chi2:
                # This frame decides which reference branch was the true pose: keep it alone.
                self._branches = [best_branch]
                best_branch.score = 0.0
                running = [p for p in running if p[1] is best_branch]
        std = math.sqrt(pairs[0][4] + best_branch.yaw_var)
        # Poses that agree on the yaw within its noise are not an ambiguity of the yaw.
        ambiguous = any(abs(_wrap(p[3] - pairs[0][3])) > max(3.0 * std, math.radians(1.0)) for p in running)
        chosen = running[0]
        prediction = self._predicted_yaw(stamp)
        if ambiguous and prediction is not None and self._last_yaw is not None:
            predicted, allowed = prediction

            def miss(pair):
                out = self._last_yaw + _wrap(c.yaw_at_reference + pair[3] - self._last_yaw)
                return abs(out - predicted) / (allowed + 3.0 * math.sqrt(pair[4] + pair[1].yaw_var))

            # Nearest to the bounded-rate prediction, in units of what is plausible.
            chosen = min(running, key=miss)
        _, branch, pose, rel, var = chosen
        rivals = [p[3] for p in running if p is not chosen]
        # Every other open reference branch's filter follows its own best pairing, so that it is
        # current if the evidence later settles on it.
        for other in self._branches:
            if other is not branch:
                mine = min((p for p in pairs if p[1] is other), key=lambda p: p[0])
                self._filtered(other, mine[3], mine[4], stamp, False)
        return branch, pose, rel, var, rivals, ambiguous

    def _filtered(self, branch: _Branch, z: float, z_var: float, stamp: float,
                  ambiguous: bool, gap: float = 0.0) -> tuple[float, float]:
        """Yaw relative to the reference and its variance, through the branch's yaw filter."""
        c = self.config
        f = branch.filter
        if c.yaw_filter_accel <= 0.0:
            return z, z_var + branch.yaw_var
        dt = stamp - f.stamp
        if dt < 0.0 or dt > c.history_timeout:
            f.restart(z, z_var, stamp)
            return f.relative
        f.predict(stamp, c.yaw_filter_accel ** 2)
        z = f.x[0] + _wrap(z - f.x[0])
        if ambiguous:
            return f.relative   # the image cannot decide: the motion model carries the yaw
        if f.innovation_chi2(z, z_var) > 16.0:
            f.restart(z, z_var, stamp)   # a 4-sigma jump: believe the image, not the motion model
        else:
            f.update(z, z_var)
        return f.relative
