"""Object yaw and height from ArUco markers glued on the side of a cylindrical object.

Pure module (no rclpy): the tracker node feeds it grey images and CameraInfo intrinsics.

The object carries one marker or a bundle of several (``tic_tracker.marker_layout``: ids, sides,
azimuths and heights on a cylinder of known radius). Everything is estimated as ONE rigid pose of the
object's body frame B (origin on the axis, z up the axis) in the camera frame. Pipeline of
``MarkerTracker.process``:

1. ``cv2.aruco.ArucoDetector`` finds the layout's ids (sub-pixel corners), after a detected frame in the
   box of the whole layout projected at its pose (``roi_margin_px``), the full frame when nothing of ours
   is found there. An id seen more than once
   (a reflection, a spare print) is listed in ``duplicate_ids``; a copy is used only if it alone fits
   as one body with the other markers, never one copy picked at random.
2. Starts: ``cv2.solvePnPGeneric(..., SOLVEPNP_IPPE_SQUARE)`` gives the two poses (the IPPE two-fold
   ambiguity, a mirror of the tilt about the line of sight) of every visible marker, each turned into a
   body pose through the marker's known place on the cylinder.
3. Joint fit: each distinct start is refined (``solvePnPRefineLM``, Levenberg-Marquardt) over ALL visible
   corners with their true 3-D positions on the bent surface. Corners of different markers are not
   coplanar, so with two markers in view the mirror pose no longer fits (three or more: one start is
   refined when it fits within the noise). The fit's Gauss-Newton covariance sigma^2 (J^T J)^-1, plus
   the part of the corner error common to a marker's corners (``corner_shift_px``), gives yaw_std.
   The body's geometry rejects impostors (a spare print,
   a moved marker, a finger over a corner): a joint fit beyond the known corner noise (chi^2 test)
   leaves out the marker it explains worst until the rest fits; a lone marker must keep the held axis
   and, of a bundle, a reachable yaw; rejected ids are reported (``rejected_ids``, ``INCONSISTENT``).
4. Disambiguation, in units of the corner noise: every surviving pose is scored
   S = SSR / sigma^2 (the residual's chi^2; sigma = max(corner_noise_px, the best fit's residual per
   degree of freedom)) plus the chi^2 of its axis against the reference's (a held object keeps its
   axis: direction and lateral place; the mirror of a single marker puts the axis 2 R sin(alpha) to
   the side, alpha the marker's angle off the line of sight). When noise merges the two IPPE minima of
   a single marker, the mirror of the found pose is scored explicitly. Poses with different yaws within
   ``decision_chi2`` of the best make the frame ``ambiguous``: its yaw_std is widened to reach every
   such yaw. A bundle frame fitted on one marker is always flagged (weak evidence). Only then does the
   bounded-rate predictor (rate clamped to ``max_turn_rate``) pick which
   one to report; it never hides an ambiguity, so a wrong pick cannot feed itself (the old lock-in).
5. Reference: the first qualifying detection after start or ``rezero``. A bundle's needs two markers
   that fit as one body (``REFERENCE_PENDING`` meanwhile; after ``reference_wait`` a one-marker frame
   is a tentative reference, every yaw flagged until two markers confirm it, dropped when contradicted).
   A confirmed reference that two-marker frames contradict three times in a row is re-taken there, the
   yaw continuing and flagged until a re-zero. If the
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
import functools
import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import scipy.special

from tic_tracker.marker_layout import MarkerLayout


class DetectionStatus(enum.Enum):
    """Outcome of processing one frame."""

    DETECTED = "detected"
    NOT_FOUND = "not_found"                    # no id of the layout in view (occluded, grazing, absent)
    NO_CAMERA_INFO = "no_camera_info"          # intrinsics not received yet: no pose from zero intrinsics
    SIZE_MISMATCH = "size_mismatch"            # image size differs from the CameraInfo's
    POSE_REJECTED = "pose_rejected"            # found, but no pose fits the corners within tolerance
    DUPLICATE_ID = "duplicate_id"              # only ids seen more than once were in view: all rejected
    REFERENCE_PENDING = "reference_pending"    # seen, but no reference yet: needs two consistent markers
    INCONSISTENT = "inconsistent"              # ids of the layout seen, but not where the object is (rejected_ids)


@dataclass(frozen=True)
class TrackerConfig:
    marker_dictionary: str = "DICT_4X4_50"     # OpenCV predefined dictionary name (single marker)
    marker_id: int = 7                         # id of the object's marker (single marker)
    marker_side: float = 0.015                 # [m] black square incl. border, along the surface (single)
    cylinder_radius: float = 0.035             # [m] radius of the surface the marker is glued on; 0 = flat
    layout: MarkerLayout | None = None         # a bundle; when given it replaces the four fields above
    corner_noise_px: float = 0.4               # [px] floor of the corner noise sigma (yaw_std, decisions);
    #                                            the detector's measured error (bench/tracker_corner_error.py)
    decision_chi2: float = 9.0                 # [1] score gap (chi^2, corner-noise units) for a pose to win
    history_timeout: float = 1.0               # [s] past confident frames feed the turn-rate predictor
    reference_wait: float = 0.5                # [s] a bundle waits this long for an unambiguous first frame
    yaw_filter_accel: float = 1.0              # [rad/s^1.5] white-acceleration density of the yaw filter; 0 = off
    max_turn_rate: float = 3.0                 # [rad/s] fastest plausible object turn (predictor's limit)
    axis_motion_m: float = 0.002               # [m] lateral axis motion allowed vs the reference (hand give)
    axis_motion_rad: float = 0.05              # [rad] axis tilt allowed vs the reference
    yaw_at_reference: float = 0.0              # [rad] yaw reported at the reference detection
    max_reprojection_error_px: float = 2.5     # [px] RMS corner error above which a pose is rejected
    consistency_chi2: float = 30.0             # [1] axis chi^2 (3 dof) vs the reference beyond which markers
    #                                            are not on the object (a spare print, a moved marker)
    corner_shift_px: float = 0.2               # [px] RMS of the part of the corner error common to a marker's
    #                                            four corners (measured 0.12-0.22, bench/tracker_corner_error.py)
    roi_margin_px: float = 24.0                # [px] after a detected frame the next is searched only in the
    #                                            box of the whole layout projected at that pose, widened by this
    #                                            (at least one marker side); the full frame when nothing is found
    #                                            there. 0 = always the full frame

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
            ("consistency_chi2", 1.0 <= self.consistency_chi2 <= 1e6, "1..1e6"),
            ("corner_shift_px", 0.0 <= self.corner_shift_px <= 10.0, "0..10 px"),
            ("roi_margin_px", 0.0 <= self.roi_margin_px <= 1000.0, "0 (always the full frame) .. 1000 px"),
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
    rejected_ids: tuple[int, ...] = ()     # layout ids seen once but left out: they contradict the object's
    #                                        geometry (the other markers, the held axis, the turn so far)
    reference_corrected: bool = False      # the reference was found wrong and re-taken at this frame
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
    cov: np.ndarray | None = None        # 6x6 covariance of (rvec, tvec), sigma^2 (J^T J)^-1 + the shift part
    shift_cov: np.ndarray | None = None  # 6x6 covariance of (rvec, tvec) per unit per-marker corner shift
    axis_cov: np.ndarray | None = None   # 3x3 covariance of the axis direction
    score: float = 0.0                   # SSR / sigma^2
    fit_chi2: float = 0.0                # SSR / corner_noise_px^2: the fit's test against the known noise
    residual: np.ndarray | None = field(default=None, repr=False)   # [px] (u, v) per corner, projected - seen
    axis_chi2: dict = field(default_factory=dict, repr=False)   # _axis_chi2 against each reference pose
    yaw_floor_var: float = 0.0           # [rad^2] second-order limit of the yaw variance (_foreshortening_floor)
    axis_frame: tuple | None = field(default=None, repr=False)   # _axis_frame, when this is a reference

    def __post_init__(self):
        self.rotation, jac = cv2.Rodrigues(self.rvec)
        # d R / d rvec from OpenCV (3 x 9, R row-major): jac[k, 3 r + j] = d R[r, j] / d rvec[k]; views.
        per_k = jac.reshape(3, 3, 3)
        self.d_column = [per_k[:, :, j].T for j in range(3)]   # each 3x3: d R[:, j] / d rvec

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


_EYE6 = np.eye(6)
_REFINE_CRITERIA = (cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 12, 1e-10)
_AMBIGUOUS_STD = math.radians(5.0)   # [rad] a frame whose yaw_std exceeds this is flagged ambiguous
_ONE_START_MARKERS = 3   # a fit of this many markers or more refines one start first (_fit)
_FAR_START_PX = 10.0   # [px] RMS over all corners beyond which a bundle's start is not refined
_PLAUSIBLE_JUMP = math.radians(10.0)   # [rad] a lone marker's yaw beyond the predicted + this is not the object
_REFERENCE_STRIKES = 3   # consecutive contradicting multi-marker frames that prove the reference wrong


@functools.lru_cache(maxsize=64)
def _chi2_limit(dof: int) -> float:
    """A fit beyond this chi^2 (``dof`` degrees of freedom, in units of corner_noise_px) is not corner
    noise: the 99.9 % quantile for corners with twice the floor's sigma. The detector's error has heavier
    tails than a normal (p99 3 x its RMS, bench/tracker_corner_error.py): at the plain 99.9 % quantile a
    third of the point-sampled frames lost a good marker; a finger or a spare print is several px off."""
    return 4.0 * float(scipy.special.chdtri(dof, 0.001))   # chi^2 inverse survival (scipy.stats: seconds)


def _markers_chi2_limit(used) -> float:
    """_chi2_limit for a fit over the markers ``used`` ((id, corners) pairs): one limit for the fit test
    (_fits), the impostor search and the one-start shortcut, counted as 2 per marker less 6, at least 1."""
    return _chi2_limit(max(2 * len(used) - 6, 1))


def _dictionary(name: str):
    return cv2.aruco.getPredefinedDictionary(getattr(cv2.aruco, name))


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """3-vector cross product (np.cross costs ~10x more for single vectors)."""
    return np.array([a[1] * b[2] - a[2] * b[1], a[2] * b[0] - a[0] * b[2], a[0] * b[1] - a[1] * b[0]])


def _finite(*arrays: np.ndarray) -> bool:
    """All entries finite: a sum is NaN or infinite as soon as one entry is (one call per array)."""
    return all(math.isfinite(float(np.add.reduce(np.ravel(a)))) for a in arrays)


def _area(corners: np.ndarray) -> float:
    """Image area [px^2] of a quadrilateral: half the cross product of its diagonals."""
    (x0, y0), (x1, y1), (x2, y2), (x3, y3) = corners.tolist()
    return 0.5 * abs((x2 - x0) * (y3 - y1) - (x3 - x1) * (y2 - y0))


def _wrap(angle: float) -> float:
    return (angle + math.pi) % (2.0 * math.pi) - math.pi


def _rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle [rad] of the rotation a^T b (trace(a^T b) = the sum of the elementwise products)."""
    c = (float(np.vdot(a, b)) - 1.0) / 2.0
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
        # A 15 mm marker at 0.5 m is 18 px, 3 px a cell, fewer where the cylinder and a 35 deg tilt
        # foreshorten it. OpenCV reads the bits from the marker warped to perspectiveRemovePixelPerCell px a
        # cell (default 4) less a 13 % margin: about two samples a cell, which a blurred edge decides. At 8
        # each cell's interior gets about 35 samples. And its adaptive threshold windows 3, 13, 23 px
        # (step 10) leave none near the marker's own scale: step 4 adds 7, 11, 15 and 19. Chosen on tuning
        # sequences (0.40-0.50 m, yaws shifted 2.5 deg, seeds 1000+ of bench_tracker_accuracy's renderer):
        # frames with a yaw 99.0 -> 99.9 %, flagged 102 -> 11 of 1800, p95 2.13 -> 1.83 deg, process()
        # 0.78 -> 0.95 ms. docs/tracker.md, "Detector parameters".
        params.perspectiveRemovePixelPerCell = 8
        params.adaptiveThreshWinSizeStep = 4
        self._detector = cv2.aruco.ArucoDetector(_dictionary(self.layout.dictionary), params)
        self._detector_params = params
        # OpenCV's marker size limits are rates of the input image's larger side: a search box gets the rates
        # that keep the full frame's limits in pixels, so that the box finds what the full frame would.
        self._perimeter_rates = (params.minMarkerPerimeterRate, params.maxMarkerPerimeterRate)
        self._roi_rates: tuple[float, float] | None = None   # the rates the detector holds now (None: full)
        self._roi: tuple[int, int, int, int] | None = None   # (x0, y0, x1, y1) where the next frame is searched
        self._index = {m.marker_id: i for i, m in enumerate(self.layout.markers)}
        self._corners_body = [self.layout.corners_body(i) for i in range(len(self.layout.markers))]
        self._frames = [self.layout.marker_frame(i) for i in range(len(self.layout.markers))]
        self._all_corners_body = np.vstack(self._corners_body)   # every marker's corners: the search box
        self._max_side = max(m.side for m in self.layout.markers)
        self._detected_pose: _Pose | None = None   # the pose of the last frame that process_detections published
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
        self._yaw_offset = 0.0       # [rad] yaw of the current reference (after a correction) over yaw_at_reference
        self._offset_var = 0.0       # [rad^2] its uncertainty
        self._reference_strikes = 0  # consecutive multi-marker frames whose axis contradicts the reference
        self._tentative = False      # the reference came from one marker: every yaw flagged until confirmed
        self._reference_doubtful = False   # a confirmed reference was found wrong and re-taken: zero in doubt
        self._duplicate_copies: dict[int, list[np.ndarray]] = {}   # this frame's ids seen more than once
        self.rejected_markers = 0    # diagnostic: detections left out as not on the object, since start
        self.reference_corrections = 0  # diagnostic: references found wrong and re-taken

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
        self._yaw_offset = self._offset_var = 0.0
        self._reference_strikes = 0
        self._tentative = self._reference_doubtful = False
        self._roi = None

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
        try:
            if not detections:
                status = DetectionStatus.DUPLICATE_ID if duplicates else DetectionStatus.NOT_FOUND
                observation = MarkerObservation(status, duplicate_ids=duplicates, **miss)
            else:
                observation = self.process_detections(detections, stamp, duplicates)
        finally:
            self._duplicate_copies = {}   # this frame's only
        self._roi = self._search_box(observation, grey.shape)
        self._detected_pose = None
        return observation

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
        poses, used, rejected, fits = self._select(used)
        first_corners = used[0][1]
        miss["rejected_ids"] = rejected
        if not poses or poses[0].rms > c.max_reprojection_error_px:
            return MarkerObservation(DetectionStatus.POSE_REJECTED, corners=first_corners,
                                     reprojection_error_px=poses[0].rms if poses else math.nan, **miss)
        if self._duplicate_copies and poses and (fits or self._branches):
            poses, used, fits = self._resolve_duplicates(poses, used, fits)
            first_corners = used[0][1]
        if self._branches and not self._plausible(poses, used, stamp):
            # Weak evidence against the body: one marker whose axis is not the held object's, or whose yaw
            # the turn so far cannot reach (a spare print, a moved marker, alone of its kind in view).
            self.rejected_markers += len(used)
            miss["rejected_ids"] = tuple(sorted(rejected + tuple(self.layout.markers[i].marker_id for i, _ in used)))
            if self._tentative:
                # Against a reference of one marker, the lone marker may be the right one: strikes against
                # the reference; three in a row and it is dropped (its frames were all flagged).
                self._reference_strikes += 1
                if self._reference_strikes >= _REFERENCE_STRIKES:
                    self._restart_reference()
            return MarkerObservation(DetectionStatus.INCONSISTENT, corners=first_corners,
                                     reprojection_error_px=poses[0].rms, **miss)
        self.rejected_markers += len(rejected)
        is_reference = not self._branches
        bundle = len(self.layout.markers) > 1
        if is_reference:
            best = poses[0].score
            open_ = [p for p in poses if p.score - best < c.decision_chi2 and
                     abs(_relative_yaw(poses[0].rotation, p.rotation)) >= 3.0 * math.sqrt(self._own_yaw_var(poses[0]))]
            strong = len(used) >= 2 and fits
            if self._pending_since is None:
                self._pending_since = stamp
            waited = stamp - self._pending_since >= c.reference_wait
            if bundle and not strong and not waited:
                # A bundle's reference needs a second marker that agrees with the first on one body (their
                # corners are not coplanar: no IPPE mirror) and a fit within the known corner noise: one
                # marker, or one with a finger over its quiet zone, would offset every later yaw. After
                # reference_wait a weak frame becomes a TENTATIVE reference: every yaw is flagged until a
                # second marker (in one frame or in a later one) agrees with its axis.
                return MarkerObservation(DetectionStatus.REFERENCE_PENDING, corners=first_corners,
                                         reprojection_error_px=poses[0].rms, **miss)
            # Only a bundle can expect another marker to settle the pose soon; one marker waits for nothing.
            wait = c.reference_wait if bundle else 0.0
            if open_ and strong and wait > 0 and not waited:
                # The first frame fits its mirror as well (a single marker near the frontal view, or far):
                # wait a little for a frame that settles the pose (the object turns, another marker comes
                # into view) rather than start from a reference that may be the mirror.
                return MarkerObservation(DetectionStatus.REFERENCE_PENDING, corners=first_corners,
                                         reprojection_error_px=poses[0].rms, **miss)
            self._pending_since = None
            self._take_reference(poses, stamp)
            self._tentative = bundle and not strong
        corrected = False
        if not is_reference and len(used) > 1 and fits and len(self._branches) == 1:
            corrected = self._check_reference(poses, stamp)
            if corrected and self._tentative:
                # A tentative reference found wrong is not carried: the yaw restarts from this frame, which
                # two markers settle (the frames under the tentative one were all flagged).
                self._restart_reference()
                return self.process_detections(detections, stamp, duplicates)
        if (self._tentative and not is_reference and len(self._branches) == 1 and len(used) > 1 and fits
                and self._axis_excess(poses) <= 0.0):
            self._tentative = False   # two markers in one frame agree with the reference's axis: confirmed
        if is_reference or corrected:
            # Every branch reads yaw_at_reference at its own frame by definition.
            chosen_branch, chosen = self._branches[0], poses[0]
            yaw_rel, yaw_var, gap = 0.0, chosen_branch.yaw_var, 0.0
            ambiguous = self._tentative or self._reference_doubtful
        else:
            chosen_branch, chosen, z, z_var, rivals, ambiguous, imprecise = self._decide(poses, stamp)
            rival_gap = max((abs(_wrap(r - z)) for r in rivals), default=0.0) if ambiguous else 0.0
            yaw_rel, yaw_var = self._filtered(chosen_branch, z, z_var, stamp, ambiguous, rival_gap)
            # An imprecise frame (no mirror, but the image pins the yaw no better than +-5 deg) still
            # informs the filter with its large variance; it is flagged like an ambiguous one.
            # A frame after a strike against the reference cannot trust it until the reference is
            # confirmed or re-taken.
            # One marker of a bundle is weak evidence: its four corners are coplanar (the IPPE mirror is
            # excluded only through the held axis) and a finger over its quiet zone moves them without
            # spoiling the fit (4 corners, 2 degrees of freedom): 10-100 deg errors with a yaw_std of 1-3
            # deg on the ring (issue 24). Its yaw is published, flagged.
            lone = bundle and len(used) == 1
            ambiguous = (ambiguous or imprecise or lone or self._reference_strikes > 0 or self._tentative
                         or self._reference_doubtful)
            # Ambiguous: the uncertainty reaches every yaw the image still allows.
            gap = max((abs(_wrap(r - yaw_rel)) for r in rivals + [z]), default=0.0) if ambiguous else 0.0
        ref = chosen_branch.pose
        raw = c.yaw_at_reference + self._yaw_offset + yaw_rel
        yaw_var += self._offset_var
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
        self._detected_pose = chosen
        return MarkerObservation(
            DetectionStatus.DETECTED, stamp=stamp, marker_id=self.layout.markers[0].marker_id, yaw=yaw,
            yaw_std=math.sqrt(max(yaw_var, 0.0)), height=height, quality=min(max(quality, 0.0), 1.0),
            rotation=rotation, translation=translation, reprojection_error_px=chosen.rms,
            ambiguous=ambiguous, is_reference=is_reference, reference_resolved=len(self._branches) == 1,
            corners=first_corners, marker_ids=tuple(self.layout.markers[i].marker_id for i, _ in used),
            duplicate_ids=duplicates, body_rotation=chosen.rotation, body_translation=chosen.tvec.copy(),
            rejected_ids=rejected, reference_corrected=corrected)

    # ------------------------------------------------------------------ the body's geometry
    def _take_reference(self, poses: list[_Pose], stamp: float) -> None:
        """The reference branches from this frame's poses (one unless its mirror cannot be excluded)."""
        c = self.config
        best = poses[0].score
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
        self._reference_strikes = 0

    def _fits(self, poses: list[_Pose], used) -> bool:
        """The best pose explains the corners within the known corner noise (chi^2 test, 99.9 %)."""
        return bool(poses) and poses[0].fit_chi2 <= _markers_chi2_limit(used)

    def _axis_excess(self, poses: list[_Pose]) -> float:
        """How far the best-explaining pose's axis is beyond ``consistency_chi2`` of a reference branch's."""
        if not self._branches or not poses:
            return 0.0
        c = self.config
        best = poses[0].score
        chi2 = min(p.score - best + self._axis_chi2(b.pose, p) for b in self._branches for p in poses
                   if p.score - best < c.decision_chi2)
        return max(chi2 - c.consistency_chi2, 0.0)

    def _select(self, used):
        """(poses, used, rejected ids, fits): the markers that are one body.

        All markers fitted jointly; if their fit is beyond the corner noise, the marker whose removal
        explains the rest best (fit chi^2 excess, plus for a single marker its axis against the
        reference's) is left out, until the rest fits. A spare print or a moved marker among real ones
        spoils the joint fit and is left out; among two, the held axis says which is the object.
        """
        c = self.config
        rejected: list[int] = []
        poses = self._fit(used)

        def badness(sub, fitted):
            if not fitted or fitted[0].rms > c.max_reprojection_error_px:
                return math.inf
            excess = max(fitted[0].fit_chi2 - _markers_chi2_limit(sub), 0.0)
            if len(sub) == 1:
                excess += self._axis_excess(fitted)
            return excess

        current = badness(used, poses)
        while len(used) > 1 and current > 0.0:
            trials = []
            candidates = range(len(used))
            if len(used) > 2 and poses:
                # The marker the joint fit explains worst is the suspect: one refit, not one per marker.
                per_marker = (poses[0].residual.reshape(len(used), 8) ** 2).sum(axis=1)
                candidates = [int(np.argmax(per_marker))]
            for k in candidates:
                sub = used[:k] + used[k + 1:]
                fitted = self._fit(sub, poses[0] if len(sub) > 1 and poses else None)
                trials.append((badness(sub, fitted), k, sub, fitted))
            score, k, sub, fitted = min(trials, key=lambda trial: trial[0])
            if not score < current and len(candidates) < len(used):
                # The worst-explained marker was not the culprit (a joint fit pulled off by an impostor
                # spreads its residual): try every marker.
                for j in range(len(used)):
                    if j != candidates[0]:
                        rest = used[:j] + used[j + 1:]
                        rest_fit = self._fit(rest, poses[0] if len(rest) > 1 else None)
                        trials.append((badness(rest, rest_fit), j, rest, rest_fit))
                score, k, sub, fitted = min(trials, key=lambda trial: trial[0])
            if not score < current:
                break
            rejected.append(self.layout.markers[used[k][0]].marker_id)
            used, poses, current = sub, fitted, score
        return poses, used, tuple(sorted(rejected)), self._fits(poses, used)

    def _plausible(self, poses: list[_Pose], used, stamp: float) -> bool:
        """A frame's markers can be the held object: for several markers that fit as one body, always
        (they outweigh one reference; _check_reference compares); a single marker must keep the held axis
        and, of a bundle, a yaw that the turn since the last confident frame can reach (a marker moved on
        the object, or a spare print standing upright, keeps an axis but not the yaw)."""
        if (len(used) > 1 and self._fits(poses, used)) or self.layout.cylinder_radius <= 0.0:
            return True   # (a flat layout has no cylinder axis to hold)
        if self._axis_excess(poses) > 0.0:
            return False
        prediction = self._predicted_yaw(stamp)
        if (len(self.layout.markers) == 1 or prediction is None or self._last_yaw is None
                or len(self._branches) != 1):
            # A one-marker layout has no other marker to have moved; its lone marker is the object.
            return True
        c = self.config
        predicted, allowed = prediction
        branch = self._branches[0]
        best = poses[0].score
        for p in poses:
            if p.score - best >= c.decision_chi2:
                continue
            rel = _relative_yaw(branch.pose.rotation, p.rotation)
            out = self._last_yaw + _wrap(c.yaw_at_reference + self._yaw_offset + rel - self._last_yaw)
            std = math.sqrt(self._yaw_var(p, branch.pose.rotation) + branch.yaw_var)
            if abs(out - predicted) <= allowed + max(4.0 * std, _PLAUSIBLE_JUMP):
                return True
        return False

    def _check_reference(self, poses: list[_Pose], stamp: float) -> bool:
        """A frame of several markers that fit as one body but whose axis is not the reference's: a strike
        against the reference. ``_REFERENCE_STRIKES`` in a row and the reference is wrong (spoilt corners
        at its frame): it is re-taken here, the yaw continuing from the last one, its variance widened by
        the axis discrepancy (the size of the old reference's error). True when re-taken."""
        if self._axis_excess(poses) <= 0.0:
            self._reference_strikes = 0
            return False
        self._reference_strikes += 1
        if self._reference_strikes < _REFERENCE_STRIKES:
            return False
        old = self._branches[0]
        tilt = math.acos(min(max(float(old.pose.axis @ poses[0].axis), -1.0), 1.0))
        if self._last_yaw is not None:
            self._yaw_offset = self._last_yaw - self.config.yaw_at_reference
        self._offset_var = self._offset_var + old.yaw_var + tilt * tilt
        self._take_reference(poses, stamp)
        self._history.clear()
        self.reference_corrections += 1
        # The yaw continues, but its zero carried the old reference's error until here: every later yaw
        # is flagged until a re-zero (object/rezero, a new grasp).
        self._reference_doubtful = not self._tentative
        return True

    def _restart_reference(self) -> None:
        """Drop a tentative reference: the next frame that qualifies becomes the reference."""
        self._branches = []
        self._pending_since = None
        self._history.clear()
        self._reference_strikes = 0
        self._tentative = False
        self.reference_corrections += 1

    def _resolve_duplicates(self, poses: list[_Pose], used, fits: bool):
        """An id seen twice: the copy that fits as one body with the other markers (within the corner
        noise) is used, the other rejected; if neither or both do, neither is used."""
        for marker_id, copies in self._duplicate_copies.items():
            index = self._index[marker_id]
            good = []
            for q in copies:
                trial = sorted(used + [(index, q)], key=lambda item: item[0])
                fitted = self._fit(trial, poses[0])
                if fitted and self._fits(fitted, trial) and self._axis_excess(fitted) <= 0.0:
                    good.append((trial, fitted))
            if len(good) == 1:
                used, poses = good[0]
                fits = True
                self.rejected_markers += len(copies) - 1
        return poses, used, fits

    # ------------------------------------------------------------------ detection
    def _search_box(self, observation: MarkerObservation, shape) -> tuple[int, int, int, int] | None:
        """Where the next frame is searched: the box of every layout marker's corners projected at this
        frame's body pose, widened by ``roi_margin_px`` (at least one marker side, for the motion between
        frames and the thresholding window around a marker's border). None (the full frame) unless this
        frame was detected. Markers turning into view lie inside the box: it spans the whole ring."""
        margin = self.config.roi_margin_px
        pose = self._detected_pose
        if margin <= 0.0 or not observation.detected or pose is None:
            return None
        intr = self._intrinsics
        projected, _ = cv2.projectPoints(self._all_corners_body, pose.rvec, pose.tvec, intr.k, intr.d)
        uv = projected.reshape(-1, 2)
        lo, hi = uv.min(axis=0), uv.max(axis=0)
        if not _finite(lo, hi):
            return None
        depth = math.sqrt(float(pose.tvec @ pose.tvec))
        pad = max(margin, float(intr.k[0, 0]) * self._max_side / max(depth, 1e-6))
        height, width = shape
        x0, y0 = max(math.floor(lo[0] - pad), 0), max(math.floor(lo[1] - pad), 0)
        x1, y1 = min(math.ceil(hi[0] + pad), width), min(math.ceil(hi[1] + pad), height)
        if x1 - x0 < 16 or y1 - y0 < 16 or (x1 - x0) * (y1 - y0) > 0.6 * width * height:
            return None   # off the image, or most of it: the full frame costs about the same
        return x0, y0, x1, y1

    def _detect(self, grey: np.ndarray):
        """detectMarkers in the search box (corners in full-frame pixels), else in the full frame."""
        if self._roi is not None:
            x0, y0, x1, y1 = self._roi
            scale = max(grey.shape) / max(x1 - x0, y1 - y0)
            self._set_perimeter_rates(tuple(rate * scale for rate in self._perimeter_rates))
            corners, ids, _rejected = self._detector.detectMarkers(grey[y0:y1, x0:x1])
            if ids is not None and any(i in self._index for i in ids.ravel().tolist()):
                offset = np.array([x0, y0], dtype=np.float32)
                return [q + offset for q in corners], ids
        # No search box, or nothing of ours in it: the full frame.
        self._set_perimeter_rates(None)
        corners, ids, _rejected = self._detector.detectMarkers(grey)
        return corners, ids

    def _set_perimeter_rates(self, rates: tuple[float, float] | None) -> None:
        if rates == self._roi_rates:
            return
        p = self._detector_params
        p.minMarkerPerimeterRate, p.maxMarkerPerimeterRate = self._perimeter_rates if rates is None else rates
        self._detector.setDetectorParameters(p)
        self._roi_rates = rates

    def _find_markers(self, grey: np.ndarray) -> tuple[dict[int, np.ndarray], tuple[int, ...]]:
        corners, ids = self._detect(grey)
        if ids is None:
            return {}, ()
        found: dict[int, list[np.ndarray]] = {}
        for q, i in zip(corners, ids.ravel().tolist(), strict=True):
            if i in self._index:   # other ids in view are not ours
                found.setdefault(i, []).append(q.reshape(4, 2).astype(np.float64))
        # The same id twice: which copy is on the object cannot be told from one frame; use neither.
        duplicates = tuple(sorted(i for i, copies in found.items() if len(copies) > 1))
        # Kept for the frame's fit: a copy that the other markers' body explains is the object's.
        self._duplicate_copies = {i: found[i] for i in duplicates}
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

    def _fit(self, used, start: _Pose | None = None) -> list[_Pose]:
        """Distinct refined body poses over all corners of ``used``, best first, with covariances.

        ``start``: refine from this pose only (a subset of two or more markers of a fitted set: its
        pose is unique, no IPPE mirror to look for). With ``_ONE_START_MARKERS`` or more markers, first
        only the better of the largest marker's two IPPE poses is refined; if that pose explains every
        corner within the corner noise (the chi^2 test of ``_fits``) no other start is: three or more
        markers at different azimuths are not coplanar, they have no mirror pose. On the ray-cast suite
        (2602 fits of 2-5 markers) the lowest-residual start always gave the best pose, and no second
        pose of 3 markers came within chi^2 33 of it (4-5 markers: never a second pose), against a
        decision gap of 9; of two markers it did (5.5), so two keep every start. A fit beyond the noise
        (an impostor, a finger) gets every start, as before.
        """
        obj = np.vstack([self._corners_body[i] for i, _ in used])
        img = np.vstack([q for _, q in used])
        poses: list[_Pose] = []
        if start is not None:
            poses = self._refine_starts(used, obj, img, [(start.rotation, start.tvec)])
        else:
            if len(used) >= _ONE_START_MARKERS:
                largest = max(used, key=lambda item: _area(item[1]))
                poses = self._refine_starts(used, obj, img, self._starts([largest]), first_only=True)
                limit = _markers_chi2_limit(used) * self.config.corner_noise_px ** 2
                if not poses or poses[0].ssr > limit:
                    poses = []
            if not poses:
                poses = self._refine_starts(used, obj, img, self._starts(used))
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
            p.fit_chi2 = p.ssr / self.config.corner_noise_px ** 2
            p.cov = sigma2 * p.cov + self.config.corner_shift_px ** 2 * p.shift_cov
            ja = p.d_column[2]   # d axis / d rvec
            p.axis_cov = ja @ p.cov[:3, :3] @ ja.T
            p.yaw_floor_var = self._foreshortening_floor(p, used, math.sqrt(sigma2)) if len(used) == 1 else 0.0
        return sorted(poses, key=lambda p: p.score)

    def _refine_starts(self, used, obj: np.ndarray, img: np.ndarray, initial, first_only: bool = False):
        """Refined distinct physical poses from the starts (R_CB, t_CB), lowest start residual first,
        each with its covariance (unit corner noise); ``first_only``: only the lowest start."""
        intr = self._intrinsics
        starts = []
        for r_cb, t_cb in initial:
            rvec = cv2.Rodrigues(r_cb)[0]
            tvec = t_cb.reshape(3, 1).copy()
            projected, _ = cv2.projectPoints(obj, rvec, tvec, intr.k, intr.d)
            starts.append((float(np.sum((projected.reshape(-1, 2) - img) ** 2)), rvec, tvec))
        starts.sort(key=lambda start: start[0])
        if first_only:
            starts = starts[:1]
        poses: list[_Pose] = []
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
        return poses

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

    def _foreshortening_floor(self, pose: _Pose, used, sigma: float) -> float:
        """Smallest yaw variance the corners can support, to second order.

        A marker alpha off the line of sight, w px wide, turned by d narrows by
        w (sin(alpha) d + cos(alpha) d^2 / 2); one sigma of yaw is the turn that narrows it by the noise
        of a measured width (sigma: the mean of two corner differences). Oblique, this is the first-order
        sigma / (w sin(alpha)), as the Gauss-Newton covariance; facing the camera the first-order term
        vanishes and d = sqrt(2 sigma / w): 6 deg for 15 mm at 0.35 m, where Gauss-Newton claimed 2 deg.
        Applied to one-marker fits only (_fit). Several markers' widths would combine as information,
        1 / sum(1 / d_i^2), but a joint fit also measures the markers' parallax, which this limit ignores:
        the smallest d_i^2 over the markers (used before issue 24's calibration) was above the joint
        fit's own variance in every multi-marker frame of the ray-cast suite, yaw_std about twice the
        error spread (96 % of unflagged frames within one sigma).
        """
        f = float(self._intrinsics.k[0, 0])
        information = 0.0
        for index, _ in used:
            r_m, c_m = self._frames[index]
            centre = pose.tvec + pose.rotation @ c_m
            depth = float(np.linalg.norm(centre))
            cos_a = min(max(float(-(pose.rotation @ r_m[:, 2]) @ centre) / depth, 1e-3), 1.0)
            sin_a = math.sqrt(max(1.0 - cos_a * cos_a, 0.0))
            w = f * self.layout.markers[index].side / depth
            alpha = math.atan2(sin_a, cos_a)
            d = 0.0
            # alpha is itself only known to about d: take the smaller angle it may be (two passes).
            for _ in range(2):
                a = max(alpha - d, 0.0)
                sa, ca = math.sin(a), math.cos(a)
                d = (-w * sa + math.sqrt(w * w * sa * sa + 2.0 * w * ca * sigma)) / (w * ca)
            if d > 0.0:
                information += 1.0 / (d * d)
        return 1.0 / information if math.isfinite(information) and information > 0.0 else 0.0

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
        pose.residual = residual
        j = jac[:, :6]  # columns: d(u, v) / d(rvec, tvec); the rest are intrinsics
        info = j.T @ j
        # A tiny ridge keeps the inverse defined for a degenerate (edge-on) view.
        pose.cov = np.linalg.inv(info + (1e-12 * float(np.trace(info))) * _EYE6)
        # A shift common to one marker's four corners (the detector's error has such a part, measured
        # RMS 0.12-0.22 px, bench/tracker_corner_error.py) does not show in the residual: across markers
        # it is parallax, i.e. yaw. Its covariance in the pose, per unit shift noise, by the sandwich
        # (J^T J)^-1 (J_s^T J_s) (J^T J)^-1 with J_s = the sum of each marker's four corners' rows.
        per_marker = j.reshape(-1, 4, 2, 6).sum(axis=1).reshape(-1, 6)
        pose.shift_cov = pose.cov @ (per_marker.T @ per_marker) @ pose.cov

    # ------------------------------------------------------------------ decisions
    def _yaw_var(self, pose: _Pose, ref_rotation: np.ndarray) -> float:
        """var(yaw) = g^T Sigma g, g = d yaw / d rvec (yaw ignores tvec), by the chain rule through
        yaw = atan2(v1, v0), v = R_ref^T x_body, with OpenCV's analytic d R / d rvec."""
        v = ref_rotation.T @ pose.rotation[:, 0]
        n2 = float(v[0] * v[0] + v[1] * v[1])
        if n2 < 1e-18:
            return math.inf
        dv = ref_rotation.T @ pose.d_column[0]
        grad = (v[0] * dv[1] - v[1] * dv[0]) / n2
        # The first-order covariance, but never below what the corners can resolve to second order.
        return max(float(grad @ pose.cov[:3, :3] @ grad), pose.yaw_floor_var)

    def _own_yaw_var(self, pose: _Pose) -> float:
        """The reference's error about its own axis: it offsets every later yaw."""
        return self._yaw_var(pose, pose.rotation)

    def _axis_chi2(self, ref: _Pose, pose: _Pose) -> float:
        """chi^2 of the axis of ``pose`` against the reference's: direction (2 dof) and lateral place (1).

        A held object keeps its axis. Depth along the line of sight is poorly measured and slip moves
        the object along its axis, so only the place across both is compared.
        """
        cached = pose.axis_chi2.get(id(ref))
        if cached is not None:
            return cached
        basis, ref_cov, h, ref_var = self._axis_frame(ref)
        e = basis @ (pose.axis - ref.axis)
        cov = basis @ pose.axis_cov @ basis.T + ref_cov
        # The 2x2 solve e^T cov^-1 e written out (np.linalg.solve costs more than the rest of this).
        det = cov[0, 0] * cov[1, 1] - cov[0, 1] * cov[1, 0]
        chi2 = float((cov[1, 1] * e[0] * e[0] - (cov[0, 1] + cov[1, 0]) * e[0] * e[1] + cov[0, 0] * e[1] * e[1])
                     / det)
        if h is not None:
            d = float(h @ (pose.tvec - ref.tvec))
            chi2 += d * d / (float(h @ pose.cov[3:, 3:] @ h) + ref_var)
        pose.axis_chi2[id(ref)] = chi2   # asked again by the selection, the reference check and _decide
        return chi2

    def _axis_frame(self, ref: _Pose):
        """The reference's side of ``_axis_chi2``, once per reference pose: the basis across its axis
        (2 x 3), the axis direction's covariance in it plus the allowed tilt, the lateral direction h
        (across the axis and the line of sight; None when they are parallel) and the variance along h of
        the reference's place plus the allowed motion."""
        if ref.axis_frame is not None:
            return ref.axis_frame
        c = self.config
        a = ref.axis
        u1 = _cross(a, np.array([1.0, 0.0, 0.0]) if abs(a[0]) < 0.9 else np.array([0.0, 1.0, 0.0]))
        u1 /= np.linalg.norm(u1)
        u2 = _cross(a, u1)
        basis = np.stack([u1, u2])
        ref_cov = basis @ ref.axis_cov @ basis.T + c.axis_motion_rad ** 2 * np.eye(2)
        h = _cross(a, ref.tvec)
        norm = float(np.linalg.norm(h))
        ref_var = 0.0
        if norm > 1e-9:
            h /= norm
            ref_var = float(h @ ref.cov[3:, 3:] @ h) + c.axis_motion_m ** 2
        else:
            h = None
        ref.axis_frame = (basis, ref_cov, h, ref_var)
        return ref.axis_frame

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
        # A yaw that the image pins no better than +-5 deg (one marker near the frontal view, far) is
        # flagged too: its error can exceed 10 deg without any mirror being involved.
        imprecise = std > _AMBIGUOUS_STD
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
        return branch, pose, rel, var, rivals, ambiguous, imprecise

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
