"""The reactive slip-avoidance law of Falco et al. 2018 (sec. IV-C, eqs. 6-10), without ROS.

Per tactile sample:

    f_n      = f / force_scale                      normalised forces (calibration.py)
    alpha    = exp(-||f_n||^2)                      slipping coefficient, eq. (6)
    e_r      = alpha - alpha_des                    control error, eq. (9)
    u_r      = K e_r                                 reactive correction, eq. (8), K in R^3
    u        = clip(u_p + u_r, lower, upper)        eq. (7), clipped to the grasp bounds (sec. V)
    E_r      = |e_r|                                 reactive pseudo-energy, eq. (10)
    reaction = E_r > reaction_threshold             (sec. V-C: 0.25)

Sign: alpha > alpha_des means the grip forces are too low (the object is about to slip); then
e_r > 0 and, with K > 0 componentwise and stroke 1 = closed, u_r closes the fingers. When the
grip is tighter than needed (alpha < alpha_des) e_r < 0 and the fingers open, never past the
registered contact (the lower grasp bound). The law is purely proportional, as in the paper:
no integral action and no rate limit, because the actuators are themselves slow and
rate-limited (a second limit here would only add lag to a reflex), and an integrator would
keep squeezing after the policy opens on purpose (the learner must be able to see the reflex's
cost E_r, not have it wound up). A proportional law leaves a steady error e_r = u_r / K, which
is what E_r reports to the learner.

ReactiveController adds the safety rules around the law (stale tactile, stale policy,
non-finite forces, missing bounds); it holds the state a node needs and nothing of ROS.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from enum import IntEnum

import numpy as np

from tic_reactive.calibration import N_FINGERS, SlipCalibration

PAPER_ALPHA_DES = 0.25            # sec. IV-C: "enough to hold the object without squeezing it"
PAPER_REACTION_THRESHOLD = 0.25   # sec. V-C: a reaction is counted when E_r > 0.25
# Physically possible fingertip forces. An FSR 406 is rated to about 10 kg (100 N; its driver flags a
# reading on the rail invalid); a normal force cannot be negative beyond the noise of a zeroed reading.
# A force outside these is a broken sensor or a bad message: taken as "firmly held" it would drive
# alpha to 0 and the command to the lower bound, i.e. open the hand.
FSR_406_RATED_FORCE_N = 100.0
FORCE_NOISE_FLOOR_N = -0.5


class GraspClass(IntEnum):
    """h: F -> O of sec. IV-C; values match tic_msgs/ReactiveState CLASS_* constants."""

    FIRMLY_HELD = 0
    NOT_FIRMLY_HELD = 1
    SLIPPED = 2


class ReactiveStatus(IntEnum):
    """Values match tic_msgs/ReactiveState STATUS_* constants."""

    OK = 0
    STALE_TACTILE = 1   # tactile older than the timeout: last safe command held
    STALE_POLICY = 2    # policy command older than the timeout (or none yet): last u_p held
    REJECTED = 3        # non-finite or invalid force sample: not used, last safe command held
    NO_BOUNDS = 4       # no grasp bounds registered yet: no command is sent


def slipping_coefficient(force, force_scale) -> float:
    """alpha_slip = exp(-||f / force_scale||^2), eq. (6). force [N] (3,), force_scale [N] (3,)."""
    f0 = force[0] / force_scale[0]
    f1 = force[1] / force_scale[1]
    f2 = force[2] / force_scale[2]
    # Scalar arithmetic: for three values it is ~10x cheaper than numpy and this runs per sample.
    return math.exp(-(f0 * f0 + f1 * f1 + f2 * f2))


def classify(alpha: float, calibration: SlipCalibration) -> GraspClass:
    """Fig. 4 classes: [0, firmly_held_below) firmly held, [.., slipped_above) not firmly held,
    [slipped_above, 1] slipped."""
    if alpha < calibration.firmly_held_below:
        return GraspClass.FIRMLY_HELD
    if alpha < calibration.slipped_above:
        return GraspClass.NOT_FIRMLY_HELD
    return GraspClass.SLIPPED


@dataclass(frozen=True)
class LawResult:
    """One evaluation of eqs. (6)-(10)."""

    alpha_slip: float
    error: float                 # e_r
    energy: float                # E_r
    reaction: bool
    u_reactive: tuple            # u_r (3,), zero when the loop is off
    command: tuple               # u (3,), inside [lower, upper]
    grasp_class: GraspClass


@dataclass(frozen=True)
class SlipLaw:
    """Eqs. (6)-(10) with their constants. gain K (3,) in stroke per unit of e_r, K >= 0."""

    gain: tuple = (1.0, 1.0, 1.0)
    alpha_des: float = PAPER_ALPHA_DES
    reaction_threshold: float = PAPER_REACTION_THRESHOLD
    calibration: SlipCalibration = field(default_factory=SlipCalibration.default)

    def __post_init__(self):
        gain = tuple(float(k) for k in np.asarray(self.gain, dtype=float).reshape(-1))
        if len(gain) != N_FINGERS or not all(math.isfinite(k) and k >= 0 for k in gain):
            raise ValueError(f"gain K must be {N_FINGERS} finite values >= 0 (stroke per unit error; "
                             f"positive closes the fingers when the grip is too weak), got {self.gain!r}")
        object.__setattr__(self, "gain", gain)
        if not 0.0 < self.alpha_des < 1.0:
            raise ValueError(f"alpha_des must be in (0, 1), got {self.alpha_des} (paper: 0.25)")
        if not 0.0 <= self.reaction_threshold <= 1.0:
            raise ValueError(f"reaction_threshold must be in [0, 1], got {self.reaction_threshold} "
                             f"(paper: 0.25)")
        # Plain floats for the per-sample path.
        object.__setattr__(self, "_scale", tuple(float(s) for s in self.calibration.force_scale))

    def evaluate(self, force, u_policy, lower, upper, active: bool = True) -> LawResult:
        """Apply eqs. (6)-(10). force [N], u_policy, lower, upper [1] are 3-sequences of finite
        values; lower <= upper. With active False the correction is zero (u = clip(u_p))."""
        alpha = slipping_coefficient(force, self._scale)          # eq. (6)
        error = alpha - self.alpha_des                           # eq. (9)
        energy = abs(error)                                       # eq. (10)
        if active:
            u_r = (self.gain[0] * error, self.gain[1] * error, self.gain[2] * error)  # eq. (8)
        else:
            u_r = (0.0, 0.0, 0.0)
        command = tuple(min(max(u_policy[i] + u_r[i], lower[i]), upper[i])   # eq. (7) + bounds
                        for i in range(N_FINGERS))
        return LawResult(alpha, error, energy, energy > self.reaction_threshold, u_r, command,
                         classify(alpha, self.calibration))


@dataclass(frozen=True)
class ControllerConfig:
    """Everything the controller needs, validated once (a node builds it from its parameters)."""

    law: SlipLaw = field(default_factory=SlipLaw)
    tactile_timeout: float = 0.05    # [s] a sample older than this is stale (5 periods at 100 Hz)
    policy_timeout: float = 0.5      # [s] policy command older than this is stale
    # [stroke/s] slew limit on u_p (0 = off). The reflex u_r acts at once; only the policy's changes
    # are limited. Why: unequal finger motion turns the object, and turning uses up the friction that
    # holds it in proportion to the yaw rate; a normal-force reflex cannot see that (no tangential
    # sensing), so fast policy steps can slip the object under a grip the reflex judges firm.
    policy_slew_rate: float = 0.0
    enabled: bool = True
    force_min: float = FORCE_NOISE_FLOOR_N   # [N] a force below this is rejected (not noise around 0)
    force_max: float = FSR_406_RATED_FORCE_N  # [N] a force above this is rejected (beyond the sensor)

    def __post_init__(self):
        if not (math.isfinite(self.force_min) and math.isfinite(self.force_max)
                and self.force_min <= 0.0 < self.force_max):
            raise ValueError(f"force_min must be <= 0 N < force_max, both finite, got {self.force_min}, "
                             f"{self.force_max}")
        if not (math.isfinite(self.tactile_timeout) and self.tactile_timeout > 0):
            raise ValueError(f"tactile_timeout must be > 0 s, got {self.tactile_timeout}")
        if not (math.isfinite(self.policy_timeout) and self.policy_timeout > 0):
            raise ValueError(f"policy_timeout must be > 0 s, got {self.policy_timeout}")
        if not (math.isfinite(self.policy_slew_rate) and self.policy_slew_rate >= 0):
            raise ValueError(f"policy_slew_rate must be >= 0 stroke/s (0 = off), got {self.policy_slew_rate}")


@dataclass(frozen=True)
class ControllerOutput:
    """What the controller decided for one tactile sample (or one watchdog tick).

    command is None only with status NO_BOUNDS (nothing may be sent without bounds). For a
    REJECTED sample alpha_slip, error and energy are NaN: the sample carried no usable force.
    """

    status: ReactiveStatus
    command: tuple | None
    u_policy: tuple
    u_reactive: tuple
    alpha_slip: float
    error: float
    energy: float
    reaction: bool
    grasp_class: GraspClass
    active: bool
    reason: str = ""             # why a sample was REJECTED or STALE_TACTILE (for the log)


class ReactiveController:
    """The reactive loop's state: grasp bounds, latest policy command, last safe command, enable.

    Times are seconds on one clock chosen by the caller (a node passes its ROS clock). Rules:
    - no bounds yet: NO_BOUNDS, no command;
    - forces non-finite, physically impossible (below force_min or above force_max) or a channel
      marked invalid: REJECTED, the sample is not used, the last safe command is held (with the
      loop off u = clip(u_p), which does not use forces);
    - sample older than tactile_timeout (or stamped more than that in the future: clocks
      disagree), or not newer than the last fresh sample (a duplicate or out of order):
      STALE_TACTILE, last safe command held; the sample's alpha is still reported;
    - policy command older than policy_timeout, or none yet: STALE_POLICY, the last u_p is held
      (none yet: the hold stroke of the grasp, see new_grasp; without one the lower bound) and the
      reflex keeps acting on it;
    - otherwise OK. The command is always inside [lower, upper].
    "Last safe command" is the last command computed from a fresh valid sample; before the
    first one it is clip(u_p) if a policy command exists, else the lower bound.
    """

    def __init__(self, config: ControllerConfig):
        self.config = config
        self.enabled = config.enabled
        self.lower: tuple | None = None
        self.upper: tuple | None = None
        self.u_policy: tuple | None = None
        self.policy_time: float | None = None
        self.last_safe_command: tuple | None = None
        self.last_tactile_time: float | None = None   # arrival time of the last sample of any kind
        self.last_fresh_stamp: float | None = None    # stamp of the last sample used (order check)
        self._slewed: tuple | None = None      # u_p after the slew limit, and when it was last advanced
        self._slew_time: float | None = None

    # ---- inputs -------------------------------------------------------------------------
    def set_bounds(self, lower, upper) -> None:
        lower = tuple(float(v) for v in lower)
        upper = tuple(float(v) for v in upper)
        if len(lower) != N_FINGERS or len(upper) != N_FINGERS:
            raise ValueError(f"grasp bounds need {N_FINGERS} values each, got {lower}, {upper}")
        for i, (lo, hi) in enumerate(zip(lower, upper, strict=True)):
            if not (math.isfinite(lo) and math.isfinite(hi) and 0.0 <= lo <= hi <= 1.0):
                raise ValueError(f"grasp bounds for finger {i} must satisfy 0 <= lower <= upper <= 1, "
                                 f"got lower={lo}, upper={hi}; bounds not changed")
        self.lower, self.upper = lower, upper
        if self.last_safe_command is not None:   # keep the held command inside the new bounds
            self.last_safe_command = self._clip(self.last_safe_command)

    def new_grasp(self, lower, upper, hold) -> None:
        """A (re-)registered grasp: new bounds, and the command equals the hand's state.

        The policy command and the last safe command of the previous rollout no longer apply: until
        a policy speaks, u_p is the hold stroke the hand reports (clipped to the bounds), never the
        lower bound (the contact stroke, where the object would fall) and never the last rollout's.
        """
        hold = tuple(float(v) for v in hold)
        if len(hold) != N_FINGERS or not all(math.isfinite(v) for v in hold):
            raise ValueError(f"hold stroke must be {N_FINGERS} finite strokes, got {hold}; grasp not changed")
        self.set_bounds(lower, upper)
        self.u_policy = self._clip(hold)
        self.policy_time = None   # reported as STALE_POLICY until the first real policy command
        self.last_safe_command = None
        self._slewed, self._slew_time = self.u_policy, None

    def set_policy(self, u_policy, now: float) -> None:
        u = tuple(float(v) for v in u_policy)
        if len(u) != N_FINGERS or not all(math.isfinite(v) for v in u):
            raise ValueError(f"policy command must be {N_FINGERS} finite strokes, got {u}; ignored")
        self.u_policy, self.policy_time = u, now

    def set_enabled(self, enabled: bool) -> None:
        self.enabled = bool(enabled)

    # ---- per sample -----------------------------------------------------------------------
    def step(self, force, stamp: float, now: float, valid=(True, True, True)) -> ControllerOutput:
        """Process one tactile sample taken at `stamp` and received at `now` [s]."""
        self.last_tactile_time = now
        law = self.config.law
        u_p = self._slewed_policy(now)
        nan = float("nan")
        if self.lower is None:
            return ControllerOutput(ReactiveStatus.NO_BOUNDS, None, u_p or (nan,) * 3, (0.0,) * 3,
                                    nan, nan, nan, False, GraspClass.SLIPPED, self.enabled)
        policy_stale = (self.policy_time is None
                        or now - self.policy_time > self.config.policy_timeout)
        f = tuple(float(v) for v in force)
        why = self._unusable(f, valid)
        if why:
            # The forces are unusable: report with NaN, hold (loop off: u_p does not need forces).
            held = self._clip(u_p) if not self.enabled else self._held_command(u_p)
            return ControllerOutput(ReactiveStatus.REJECTED, held, u_p, (0.0,) * 3, nan, nan, nan,
                                    False, GraspClass.SLIPPED, self.enabled, why)
        result = law.evaluate(f, u_p, self.lower, self.upper, active=self.enabled)
        age = now - stamp
        stale = ""
        if abs(age) > self.config.tactile_timeout:
            stale = f"{age:.3f} s old (timeout {self.config.tactile_timeout} s)"
        elif self.last_fresh_stamp is not None and stamp <= self.last_fresh_stamp:
            # a duplicate or a sample overtaken by a newer one carries nothing newer than what was used
            stale = (f"stamp {stamp:.6f} not after the last fresh sample's {self.last_fresh_stamp:.6f} "
                     "(duplicate or out of order)")
        if stale:
            return ControllerOutput(ReactiveStatus.STALE_TACTILE, self._held_command(u_p), u_p,
                                    (0.0,) * 3, result.alpha_slip, result.error, result.energy,
                                    result.reaction, result.grasp_class, self.enabled, stale)
        self.last_fresh_stamp = stamp
        self.last_safe_command = result.command
        status = ReactiveStatus.STALE_POLICY if policy_stale else ReactiveStatus.OK
        return ControllerOutput(status, result.command, u_p, result.u_reactive, result.alpha_slip,
                                result.error, result.energy, result.reaction, result.grasp_class,
                                self.enabled)

    def tactile_silent(self, now: float) -> bool:
        """True when no tactile sample arrived for longer than tactile_timeout (watchdog)."""
        return (self.last_tactile_time is None
                or now - self.last_tactile_time > self.config.tactile_timeout)

    def hold(self) -> ControllerOutput:
        """Watchdog output while tactile is silent: the last safe command, STALE_TACTILE."""
        nan = float("nan")
        u_p = self._policy_or_default()
        if self.lower is None:
            return ControllerOutput(ReactiveStatus.NO_BOUNDS, None, u_p or (nan,) * 3, (0.0,) * 3,
                                    nan, nan, nan, False, GraspClass.SLIPPED, self.enabled)
        return ControllerOutput(ReactiveStatus.STALE_TACTILE, self._held_command(u_p), u_p,
                                (0.0,) * 3, nan, nan, nan, False, GraspClass.SLIPPED, self.enabled)

    # ---- helpers --------------------------------------------------------------------------
    def _unusable(self, f: tuple, valid) -> str:
        """Why a force sample cannot be used ("" when it can)."""
        if len(f) != N_FINGERS:
            return f"{len(f)} forces, expected {N_FINGERS}"
        if not all(math.isfinite(v) for v in f):
            return "NaN or infinite force"
        lo, hi = self.config.force_min, self.config.force_max
        if not all(lo <= v <= hi for v in f):
            return f"force outside the physically possible [{lo}, {hi}] N"
        if not all(valid):
            return "a channel is marked invalid"
        return ""

    def _slewed_policy(self, now: float):
        """u_p moved towards the latest policy command by at most policy_slew_rate * elapsed time."""
        target = self._policy_or_default()
        rate = self.config.policy_slew_rate
        if target is None or rate <= 0.0:
            # Off (the paper's law has no slew limit). When on, it acts with the loop on or off: it is
            # a named addition of the command path (slew_limit), applied to every strategy alike.
            self._slewed, self._slew_time = target, now
            return target
        if self._slewed is None or self._slew_time is None:
            self._slewed, self._slew_time = target, now
            return target
        limit = rate * max(0.0, now - self._slew_time)
        self._slewed = tuple(prev + min(max(goal - prev, -limit), limit)
                             for prev, goal in zip(self._slewed, target, strict=True))
        self._slew_time = now
        return self._slewed

    def _policy_or_default(self):
        if self.u_policy is not None:
            return self.u_policy
        return self.lower   # no policy yet: stay at the registered grasp (may be None)

    def _clip(self, u) -> tuple:
        return tuple(min(max(u[i], self.lower[i]), self.upper[i]) for i in range(N_FINGERS))

    def _held_command(self, u_p) -> tuple:
        if self.last_safe_command is not None:
            return self.last_safe_command
        return self._clip(u_p)
