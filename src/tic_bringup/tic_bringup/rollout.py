"""What one rollout is, pure: the learning state built from sensor streams, and the trajectory.

The learner's state is sampled once per control period dt (paper eq. 1, x_{t+1} = g(x_t, u_t)):
  - yaw: the tracker's latest detection (rad, relative to the grasp reference); when the marker is
    lost the last detected yaw is held and the step is flagged, never invented;
  - forces: the mean of the tactile samples received during the last period (N), which filters the
    FSR noise at the rate the learner works at.
Which of these the learner sees depends on the strategy (visual RL sees yaw only).
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass, field

import numpy as np

FULL_STATE_NAMES = ("yaw", "f_thumb", "f_index", "f_middle")


def state_indices(names) -> list[int]:
    """Columns of the full state (FULL_STATE_NAMES) that a strategy's state `names` select."""
    return [FULL_STATE_NAMES.index(n) for n in names]


# [s] how old the yaw is that a policy step acts on through the graph: median 94 ms (p10 66, p90 146 ms;
# rendering, DDS, detection and the executor's sampling; `python -m tic_experiment.yaw_lag`, docs/experiment.md
# "Session 7"). The experiment's in-process default, so that Table I sees the loop the graph has.
GRAPH_CAMERA_LATENCY_S = 0.094


class Strategy(enum.Enum):
    """The paper's three configurations (sec. V)."""

    VISUAL_RL = "visual"  # state phi, cost (11), reactive loop off, no tactile
    VISUO_TACTILE_RL = "visuo_tactile"  # state (phi, f), cost (12)-(14), reactive loop off
    TIC = "tic"  # state (phi, f), cost (2) = 0.5 E_p + 0.5 E_r, reactive loop on

    @property
    def state_names(self) -> tuple[str, ...]:
        return FULL_STATE_NAMES[:1] if self is Strategy.VISUAL_RL else FULL_STATE_NAMES

    @property
    def reactive_enabled(self) -> bool:
        return self is Strategy.TIC

    @property
    def label(self) -> str:
        return {"visual": "Visual RL", "visuo_tactile": "Visuo-tactile RL", "tic": "TIC"}[self.value]


class Addition(enum.Enum):
    """Named additions to the paper's method: each one has its own Table I row ("tic+slew_limit").

    The row "tic" (and "visual", "visuo_tactile") is the paper's method alone. An addition given to a
    row acts identically on every strategy it is given to (the command path and the learner are the
    same for all strategies except what the paper changes between them); where an addition has
    nothing to act on in a strategy (no_Er_cost without E_r in the cost) it changes nothing there.
    """

    # [stroke/s] 0.15 slew limit on u_p in the reactive layer's command path, loop on or off
    # (SLEW_LIMIT_RATE). Not in the paper: it keeps fast policy steps from turning the object faster
    # than friction allows (docs/experiment.md has the measurements that motivated it).
    SLEW_LIMIT = "slew_limit"
    # The visuo-tactile cost's f_des at the paper's literal 2 N per finger (eq. 14) instead of the
    # force at alpha_des for this object's calibration (the default, the rule TIC's alpha_des follows).
    PAPER_FDES_2N = "paper_fdes_2N"
    # TIC's cost without E_r (lambda2 = 0, so c = E_p): the paper's Fig. 8 ablation.
    NO_ER_COST = "no_Er_cost"
    # The GP also sees the previous policy command, (x_t, u_{t-1}, u_t) -> x_{t+1} - x_t, carried as a
    # state in the prediction (tic_pilco.propagation.propagate_step_carried). Not in the paper: the
    # actuators lag their command (50 ms, at most 0.4 stroke/s), so the command of the step before is
    # where the fingers are still going, which the state (yaw, forces) shows only in part.
    PREV_COMMAND = "prev_command"
    # The first rollout applies per-step random actions (a new uniform draw from the middle half of the
    # grasp range at every step), pilco-matlab's convention for its first rollouts, instead of the
    # paper's randomly initialised linear policy ("At the first rollout, the policy is initialized
    # randomly", Fig. 7; learning.first_policy_weight_scale). Until issue 21 this was the default.
    RANDOM_ACTIONS_FIRST = "random_actions_first"
    # The policy search by pilco-matlab's minimize.m method (tic_pilco.optimize.PolicyOptimiser.
    # BFGS_LINE_SEARCH: dense BFGS, Wolfe-Powell line search with extrapolation, max_policy_iter line
    # searches) instead of scipy's L-BFGS-B (max_policy_iter iterations). The paper names PILCO [23] for
    # the policy search and no optimiser; on the cart-pole (docs/pilco.md, issue 26) this search is what
    # took the seeds L-BFGS-B left in a poor optimum to the swing-up.
    MINIMIZE_SEARCH = "minimize_search"
    # Each policy search also starts from POLICY_RESTARTS random policies (the weights a new policy gets),
    # with the same budget each, and the lowest predicted J wins (tic_pilco.pilco.PilcoLearner's
    # policy_restarts). Not in the paper, whose search is PILCO's single warm start. Measured (tuning seeds,
    # docs/experiment.md): trials that end away from the goal with an accurate model, the predicted final
    # yaw where the measured one is (cup 80-88 deg, bottle -47 deg against the goals 70 and -60), their
    # warm start's J above a learned trial's; the warm-started search does not leave that optimum.
    POLICY_RESTARTS = "policy_restarts"
    # The learned policies are PILCO's radial-basis-function network (tic_pilco.policies.RBFPolicy,
    # LearnerSettings.n_basis centres on the state, squashed like the linear one) instead of the paper's
    # linear policy, eq. (4); the first rollout stays the paper's random linear policy. Not in the paper.
    # Why measured (docs/experiment.md): the trials that neither learn nor slip end with an accurate model
    # past or short of the band, a policy-class limit a linear map of (yaw, forces) may set.
    RBF_POLICY = "rbf_policy"

    @classmethod
    def parse(cls, values) -> tuple[Addition, ...]:
        """Additions from strings (e.g. args.additions), in a fixed order; a clear error for unknown ones."""
        if isinstance(values, str):
            values = [values]
        known = {a.value: a for a in cls}
        parsed = []
        for value in values or ():
            if isinstance(value, Addition):
                parsed.append(value)
                continue
            if value not in known:
                raise ValueError(f"unknown addition {value!r}; allowed: {sorted(known)}")
            parsed.append(known[value])
        return tuple(a for a in cls if a in parsed)


SLEW_LIMIT_RATE = 0.15  # [stroke/s] what Addition.SLEW_LIMIT sets (reactive_node's policy_slew_rate)
# what Addition.POLICY_RESTARTS sets: chosen before measuring it (each restart costs one more search's
# time), not tuned
POLICY_RESTARTS = 2


def policy_slew_rate(additions) -> float:
    """[stroke/s] the command path's slew limit on u_p for these additions (0 = off, the paper's)."""
    return SLEW_LIMIT_RATE if Addition.SLEW_LIMIT in Addition.parse(additions) else 0.0


@dataclass(frozen=True)
class RolloutSettings:
    """Timing of a rollout. The paper leaves horizon and time step open (see docs/experiment.md).

    dt 0.5 s: long enough that a policy step's effect is over within the step, so that x_{t+1} depends on
    (x_t, u_t) and not on the command before, which the learner's state (yaw, forces) does not hold. The
    largest step of a learned rollout moves a finger 0.08 stroke (median; interquartile 0.03-0.16, tuning
    seeds at 0.25 s); at the actuators' 0.4 stroke/s (DESIGN.md) that takes 0.2 s, after their 50 ms lag and
    the yaw's 94 ms age (GRAPH_CAMERA_LATENCY_S): 0.34 s in all, more than the 0.25 s the step was until
    session 26, less than 0.5 s. Chosen from that arithmetic, then measured on the tuning
    seeds (docs/experiment.md, "The learner's time step"). 16 tracker frames per step. horizon 8 steps =
    4 s: the simulated fingers turn the cup by 70 deg in about 2-3 s, leaving time to settle. hold_time
    10 s: paper sec. V ("the object does not slip for 10 s after the policy execution is over").
    """

    dt: float = 0.5
    horizon: int = 8
    hold_time: float = 10.0

    def __post_init__(self):
        if not (0.01 <= self.dt <= 5.0):
            raise ValueError(f"dt={self.dt} s out of range [0.01, 5]")
        if not (1 <= self.horizon <= 1000):
            raise ValueError(f"horizon={self.horizon} out of range [1, 1000]")
        if not (0.0 <= self.hold_time <= 120.0):
            raise ValueError(f"hold_time={self.hold_time} s out of range [0, 120]")


class StateAssembler:
    """Builds x_t from the asynchronous tactile and object streams."""

    def __init__(self):
        self._force_sum = np.zeros(3)
        self._force_count = 0
        self._last_force = np.zeros(3)
        self.yaw: float | None = None
        self.yaw_fresh = False

    def add_tactile(self, force) -> None:
        force = np.asarray(force, dtype=float)
        if force.shape != (3,) or not np.all(np.isfinite(force)):
            return  # the reactive node reports rejected samples; the learner just skips them
        self._force_sum += force
        self._force_count += 1
        self._last_force = force

    def add_object(self, detected: bool, yaw: float) -> None:
        if detected and math.isfinite(yaw):
            self.yaw = float(yaw)
            self.yaw_fresh = True

    @property
    def ready(self) -> bool:
        return self.yaw is not None and (self._force_count > 0 or np.any(self._last_force))

    def sample(self) -> tuple[np.ndarray, bool]:
        """x = (yaw, f_thumb, f_index, f_middle) and whether the yaw was detected since the last sample."""
        if self.yaw is None:
            raise RuntimeError("no object state yet: is the tracker running and the marker visible?")
        force = self._force_sum / self._force_count if self._force_count else self._last_force
        fresh = self.yaw_fresh
        self._force_sum = np.zeros(3)
        self._force_count = 0
        self.yaw_fresh = False
        return np.concatenate([[self.yaw], force]), fresh


# The streams a rollout depends on, and who sends them: a silent stream names its node in the error.
STREAM_SOURCES = {
    "tactile": "the hand driver (hand_driver or sim_hand)",
    "object/state": "the tracker (or the camera feeding it)",
    "reactive/state": "reactive_node",
    "sim/truth": "sim_hand (slip_source 'truth' judges slip from it)",
}


class StreamWatchdog:
    """Last arrival time of each stream a rollout needs; says which ones went silent and for how long.

    A node that dies mid-rollout stops its stream. Without this check the rollout would go on with
    the last value held (StateAssembler keeps the last force and yaw) and the learner would fit its
    GP to a frozen state. Times are the caller's monotonic clock in seconds.
    """

    def __init__(self, streams, timeout: float):
        if not timeout > 0.0:
            raise ValueError(f"stream timeout must be > 0 s, got {timeout}")
        unknown = [s for s in streams if s not in STREAM_SOURCES]
        if unknown:
            raise ValueError(f"unknown streams {unknown}; known: {list(STREAM_SOURCES)}")
        self.timeout = float(timeout)
        self._last = {name: None for name in streams}
        self._checked: float | None = None     # the caller's previous check
        self.stall_total = 0.0                  # [s] of the caller's own delay credited since restart
        self.stall_max = 0.0

    def arrived(self, stream: str, now: float) -> None:
        if stream in self._last:
            self._last[stream] = now

    def restart(self, now: float) -> None:
        """Start of a rollout: every stream gets one timeout from now to (re)appear."""
        for name in self._last:
            self._last[name] = now
        self._checked = now
        self.stall_total = self.stall_max = 0.0

    def silent(self, now: float, period: float | None = None) -> list[tuple[str, float]]:
        """(stream, seconds since its last message) for each stream silent longer than the timeout.

        ``period``: how long after its previous check the caller meant to check again. Time beyond
        that is the caller's own delay, not the sources' silence: on a saturated machine the
        caller's process (normal priority) can go unscheduled for seconds, and the messages sent
        meanwhile wait in DDS until its callbacks run, so the first check after such a stall found
        every stream "silent" at once (a rollout aborted at load 20 with all four streams 2.1-2.3 s
        old, bench/bench_graph_under_load.py). The stall is credited to every stream; a source that
        really stopped is still found, one timeout after its last message plus the caller's stalls.
        """
        if period is not None and self._checked is not None:
            stall = now - self._checked - period
            if stall > 0.0:
                self.stall_total += stall
                self.stall_max = max(self.stall_max, stall)
                for name, last in self._last.items():
                    if last is not None:
                        self._last[name] = last + stall
        self._checked = now
        return [(name, now - last) for name, last in self._last.items()
                if last is not None and now - last > self.timeout]

    def describe(self, now: float) -> str:
        """What went silent and who sends it, plus the streams that are on their way to silence.

        The second part matters because one dead node stops several streams a few milliseconds
        apart (sim_hand sends tactile at 100 Hz and the camera images behind object/state at
        30 Hz). The first stream over the timeout can belong to the node that depends on the dead one.
        """
        over = self.silent(now)
        text = "; ".join(f"no {name} for {age:.2f} s (timeout {self.timeout:g} s): has {STREAM_SOURCES[name]} "
                         f"stopped?" for name, age in over)
        over_names = {name for name, _ in over}
        also = [(name, now - last) for name, last in self._last.items()
                if name not in over_names and last is not None and now - last > 0.5 * self.timeout]
        if also:
            text += "; also silent for more than half the timeout: " + ", ".join(
                f"{name} for {age:.2f} s (from {STREAM_SOURCES[name]})" for name, age in also)
        return text


@dataclass
class RolloutRecord:
    """A finished rollout, in the learner's units. States always hold the full (yaw, 3 forces)."""

    dt: float
    states: np.ndarray  # (T+1, 4)
    actions: np.ndarray  # (T, 3) u_p, what the policy asked for
    applied: np.ndarray  # (T, 3) u sent to the hand (u_p + u_r, clipped)
    reactive_energy: np.ndarray  # (T+1,) mean E_r over each period
    reactions: np.ndarray  # (T+1,) tactile samples with E_r > threshold in each period
    yaw_detected: np.ndarray  # (T+1,) bool
    slipped: bool = False
    final_yaw: float = float("nan")  # [rad] at the end of the hold (paper: the goal is judged after it)
    slip_displacement: float = 0.0
    notes: list[str] = field(default_factory=list)
    hold_end_seen: bool | None = None  # the marker was detected at the end of the hold (None: not observed)
    policy_end_yaw: float = float("nan")  # [rad] the last state's yaw, at the end of the policy phase
    # (3,) the command in force when the rollout started (the hold stroke of the re-grasp: the command
    # equals it until a policy speaks); the previous action of step 0 for Addition.PREV_COMMAND
    initial_command: np.ndarray | None = None

    def end_hold(self, yaw: float, seen: bool) -> None:
        """The yaw the tracker gave at the end of the hold: what the goal is judged on.

        The command keeps acting for the whole hold (10 s), and the object can still move in it
        (creep, the reflex's squeeze turning it through the fingers' asymmetry), so the end of the
        policy phase is not where the object stays.
        """
        self.final_yaw, self.hold_end_seen = float(yaw), bool(seen)

    @property
    def length(self) -> int:
        return len(self.actions)

    def learning_data(self, state_names=FULL_STATE_NAMES) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(x_t, u_t, x_{t+1}) for the GP; u is u_p (see docs: the GP learns the closed loop
        including the reactive correction, which is part of the environment seen by the policy)."""
        x = self.states[:, state_indices(state_names)]
        return x[:-1], self.actions, x[1:]

    @property
    def final_yaw_seen(self) -> bool:
        """The tracker detected the marker at the end of the hold, or, when the hold was not
        observed, during the last step (else final_yaw is held over)."""
        if self.hold_end_seen is not None:
            return self.hold_end_seen
        return bool(len(self.yaw_detected)) and bool(self.yaw_detected[-1])

    def measured_transitions(self) -> np.ndarray:
        """(T,) bool: transition t -> t+1 ends on a step whose yaw the tracker measured.

        A step without a detection holds the last detected yaw (StateAssembler), and that value says
        nothing about where the object went. Learning from such transitions teaches the GP that the
        object stops wherever the marker leaves the camera's view. x_0 is always measured: a rollout
        starts only once the tracker has a yaw.
        """
        detected = np.asarray(self.yaw_detected, dtype=bool)
        if detected.shape != (self.length + 1,):
            return np.ones(self.length, dtype=bool)   # no flags (e.g. an old result): trust every step
        return detected[1:].copy()

    @property
    def total_reactions(self) -> int:
        return int(np.sum(self.reactions))


class RolloutBuffer:
    """Collects the per-step samples of one rollout."""

    def __init__(self, dt: float):
        self.dt = dt
        self.states: list[np.ndarray] = []
        self.actions: list[np.ndarray] = []
        self.applied: list[np.ndarray] = []
        self.energy: list[float] = []
        self.reactions: list[int] = []
        self.detected: list[bool] = []

    def add_state(self, x, detected: bool, energy: float, reactions: int) -> None:
        self.states.append(np.asarray(x, dtype=float).copy())
        self.detected.append(bool(detected))
        self.energy.append(float(energy))
        self.reactions.append(int(reactions))

    def add_action(self, u_policy, u_applied) -> None:
        self.actions.append(np.asarray(u_policy, dtype=float).copy())
        self.applied.append(np.asarray(u_applied, dtype=float).copy())

    def finish(self, slipped: bool, slip_displacement: float = 0.0) -> RolloutRecord:
        if len(self.states) != len(self.actions) + 1:
            raise RuntimeError(f"rollout has {len(self.states)} states for {len(self.actions)} actions")
        states = np.array(self.states)
        return RolloutRecord(
            dt=self.dt, states=states, actions=np.array(self.actions).reshape(-1, 3),
            applied=np.array(self.applied).reshape(-1, 3), reactive_energy=np.array(self.energy),
            reactions=np.array(self.reactions, dtype=int), yaw_detected=np.array(self.detected),
            slipped=slipped, final_yaw=float(states[-1, 0]), slip_displacement=float(slip_displacement),
            policy_end_yaw=float(states[-1, 0]))
