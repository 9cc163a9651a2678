"""The hardware driver's logic, without ROS: what to do with each line, command, tick and reset.

``HandDriverCore`` is a hardware-interface layer in the ros2_control "rrbot" sense: it reads state
(finger positions from the Artichoke firmware, FSR counts from our board) and writes commands; it
runs no controller. On activation (every time the position stream starts or resumes) the command
is set to the measured position, so the first line written holds the fingers where they are.

Everything time-dependent takes ``now`` (host monotonic seconds), so the tests drive it with a fake
clock. The ROS node (driver_node.py) only moves messages and serial lines in and out. Methods are
called from several threads (two serial readers, the executor); one lock serialises them.
"""

from __future__ import annotations

import enum
import math
import threading
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from . import artichoke, fsr_board
from .fsr_calibration import FsrCalibration
from .protocol import LineRejected


class HandStatus(enum.IntEnum):
    """Matches tic_msgs/HandState STATUS_* constants."""
    OK = 0
    STALE = 1
    DISCONNECTED = 2
    FAULT = 3
    CLOCK_FAULT = 4     # the FSR board's clock cannot be trusted; commands still forwarded (see _status)


# Statuses in which commands go to the hand. A clock fault does not hold them: the stamps are still
# the best estimate (never later than arrival) and holding would blind the reflex, not protect it.
_FORWARDING = (HandStatus.OK, HandStatus.CLOCK_FAULT)


class CommandVerdict(enum.Enum):
    FORWARDED = "forwarded"
    REJECTED_SHAPE = "rejected: not 3 strokes"
    REJECTED_NOT_FINITE = "rejected: NaN or infinite stroke"
    REJECTED_OUT_OF_RANGE = "rejected: stroke outside [0, 1]"
    HELD = "not forwarded: hand not ready (stale, disconnected or fault)"


class ResetOutcome(enum.Enum):
    REGISTERED = "grasp registered from the measured strokes"
    RETURNING = "returning to the registered grasp"
    REFUSED_DROPPED = "refused: the object was dropped"
    REFUSED_NOT_READY = "refused: no fresh finger positions"
    REFUSED_NO_CONTACT = "refused: registering a grasp needs every fingertip in contact"
    REFUSED_FAULT = "refused: the driver is in fault"


class Level(enum.IntEnum):
    DEBUG = 10
    INFO = 20
    WARN = 30
    ERROR = 40


@dataclass(frozen=True)
class CoreConfig:
    finger_speed: int = 200                 # Artichoke S for every finger command (0-255)
    command_period: float = 0.02            # [s] minimum spacing of finger lines (the firmware merges closer ones)
    command_deadband: int = 0               # [P units] resend a finger only when its target moved more
    stale_timeout: float = 0.25             # [s] no line for this long: STALE, commands held
    fault_timeout: float = 1.0              # [s] hand stream silent this long: A5 emergency stop, FAULT
    require_tactile: bool = True            # a stale FSR stream also holds commands (the loop is blind)
    fsr_saturation_counts: int = 1020       # readings at or above: channel invalid (divider on the rail)
    drop_force_threshold: float = 0.1       # [N] every fingertip below this ...
    drop_confirm_time: float = 0.5          # [s] ... for this long, after contact was seen: a drop
    hold_margin: float = 0.24               # [1] the registered (holding) strokes are this far past contact
    stroke_span: float = 0.55               # [1] bounds: lower = contact, upper = contact + span (<= 1)
    banner_timeout: float = 3.0             # [s] hand-shake: wait for the firmware banner
    reply_timeout: float = 15.0             # [s] hand-shake: wait for a toggle reply (demo cycle)
    log_throttle: float = 2.0               # [s] repeated faults of one kind are logged at most this often


@dataclass
class HandSample:
    stroke: np.ndarray                      # (3,) measured, thumb/index/middle
    commanded: np.ndarray                   # (3,) current command target
    status: HandStatus
    message: str


@dataclass
class TactileSample:
    stamp: float                            # host monotonic time of the reading (board clock mapped)
    force: np.ndarray                       # (3,) [N]
    raw: np.ndarray                         # (3,) counts
    valid: np.ndarray                       # (3,) bool


class DropDetector:
    """A drop on hardware: after contact was seen since the grasp was registered, every fingertip
    force stays below ``threshold`` for ``confirm_time``. Sticky until ``arm`` (a confirmed reset)."""

    def __init__(self, threshold: float, confirm_time: float):
        self.threshold = threshold
        self.confirm_time = confirm_time
        self.armed = False
        self.dropped = False
        self.dropped_at: float | None = None
        self._contact_seen = False
        self._released_since: float | None = None

    def arm(self):
        self.armed = True
        self.dropped = False
        self.dropped_at = None
        self._contact_seen = False
        self._released_since = None

    def update(self, force, now: float) -> bool:
        """True exactly once, when a drop is detected."""
        if not self.armed or self.dropped:
            return False
        if np.any(np.asarray(force) >= self.threshold):
            self._contact_seen = True
            self._released_since = None
            return False
        if not self._contact_seen:
            return False
        if self._released_since is None:
            self._released_since = now
        if now - self._released_since >= self.confirm_time:
            self.dropped = True
            self.dropped_at = now
            return True
        return False


class _Throttle:
    def __init__(self, period: float):
        self.period = period
        self._last: dict = {}
        self._suppressed: dict = {}

    def allow(self, key, now: float) -> tuple[bool, int]:
        last = self._last.get(key)
        if last is None or now - last >= self.period:
            self._last[key] = now
            return True, self._suppressed.pop(key, 0)
        self._suppressed[key] = self._suppressed.get(key, 0) + 1
        return False, 0


@dataclass
class _Stream:
    name: str
    connected: bool = False
    last_line_at: float | None = None      # last valid data line
    why: str = "not connected yet"
    rejected: dict = field(default_factory=dict)


class HandDriverCore:
    def __init__(self, config: CoreConfig, stroke_map: artichoke.StrokeMap, calibration: FsrCalibration,
                 log: Callable[[Level, str], None] = lambda level, msg: None):
        self.config = config
        self.map = stroke_map
        self.calibration = calibration
        self._log_fn = log
        self._throttle = _Throttle(config.log_throttle)
        self._lock = threading.RLock()
        self.session = artichoke.ArtichokeSession(config.banner_timeout, reply_timeout=config.reply_timeout)
        self.scheduler = artichoke.CommandScheduler(3, config.command_deadband)
        self.clock = fsr_board.BoardClock()
        self.drop = DropDetector(config.drop_force_threshold, config.drop_confirm_time)
        self.hand = _Stream("hand")
        self.fsr = _Stream("FSR board")
        self.measured: np.ndarray | None = None       # (3,) stroke
        self.measured_position: np.ndarray | None = None
        self.last_force: np.ndarray | None = None       # (3,) [N] latest tactile sample
        self.fault: str | None = None                 # latched reason, cleared by a confirmed reset
        self.grasp_stroke: np.ndarray | None = None
        self.bounds: tuple[np.ndarray, np.ndarray] | None = None
        self.estops_sent = 0
        self._needs_activation = True
        self._estop_pending = False
        self._fsr_protocol_ok = True
        # when the last line was written to the hand: the decision's time here, then the write's own
        # time through line_written (a line that left late must not let the next one follow closely)
        self._last_line_at = -math.inf

    # -- logging -------------------------------------------------------------------------------
    def _log(self, level: Level, msg: str):
        self._log_fn(level, msg)

    def _log_throttled(self, key, level: Level, msg: str, now: float):
        ok, suppressed = self._throttle.allow(key, now)
        if ok:
            self._log(level, msg + (f" ({suppressed} more since the last report)" if suppressed else ""))

    def count_rejected(self, stream: _Stream, reason, line_or_detail: str, now: float):
        stream.rejected[reason] = stream.rejected.get(reason, 0) + 1
        self._log_throttled((stream.name, reason), Level.WARN,
                            f"{stream.name}: dropped a line, {line_or_detail}", now)

    # -- hand link -----------------------------------------------------------------------------
    def on_hand_link(self, connected: bool, why: str, now: float) -> list[str]:
        with self._lock:
            was = self.hand.connected
            self.hand.connected = connected
            self.hand.why = why
            self.hand.last_line_at = None  # nothing from the old connection counts for the new one
            self.scheduler.deactivate()
            self._needs_activation = True
            self.session.start(now)       # a (re)opened port resets the board: hand-shake from scratch
            if connected:
                self._log(Level.INFO, f"hand: {why}; starting the hand-shake")
            elif was:
                self._log(Level.WARN, f"hand: {why}; commands held, reconnecting")
            else:
                self._log_throttled(("hand", "reopen"), Level.WARN, f"hand: {why}; retrying", now)
            return []

    def on_hand_fault(self, fault, now: float):
        with self._lock:
            self.count_rejected(self.hand, fault.fault, f"{fault.fault.value} ({fault.detail})", now)

    def on_hand_line(self, line: str, now: float) -> tuple[list[str], HandSample | None]:
        """Lines to write back, and the state sample to publish (None when the line is not one)."""
        with self._lock:
            try:
                item = artichoke.parse_line(line)
            except LineRejected as exc:
                self.count_rejected(self.hand, exc.fault, str(exc), now)
                return [], None
            was = self.session.state
            out, events = self.session.on_line(item, now)
            for event in events:
                self._on_session_event(event, now)
            if self.session.state is not was:
                self._log(Level.INFO, f"hand: hand-shake {was.value} -> {self.session.state.value}")
            if isinstance(item, artichoke.TextLine):
                if item.kind is not artichoke.Reply.OTHER:
                    self._log(Level.DEBUG, f"hand firmware: {item.text}")
                return out, None
            if not self.session.streaming:
                return out, None
            self.hand.last_line_at = now
            self.measured_position = self.map.raw_to_position(item.raw)
            self.measured = self.map.raw_to_stroke(item.raw)
            if self._needs_activation and self.fault is None:
                self.scheduler.activate(self.measured_position)      # command := state (no jump)
                self._needs_activation = False
                self._log(Level.INFO, f"hand: active, holding the measured strokes "
                                      f"{np.round(self.measured, 3).tolist()}")
            status, message = self._status(now)
            return out, HandSample(self.measured.copy(), self.commanded(), status, message)

    def _on_session_event(self, event, now):
        if event is artichoke.SessionEvent.FIRMWARE_RESTARTED:
            self.scheduler.deactivate()
            self._needs_activation = True
            self._log(Level.WARN, "hand: the firmware restarted (banner while streaming); hand-shake again")
        elif event is artichoke.SessionEvent.HANDSHAKE_FAILED:
            self._enter_fault(f"hand-shake failed: {self.session.reason}", now)
        elif event is artichoke.SessionEvent.STREAMING_STARTED:
            self.hand.last_line_at = now
            self._log(Level.INFO, "hand: research mode on, finger positions streaming")
        elif event is artichoke.SessionEvent.MOTORS_STOPPED:
            self._log(Level.INFO, "hand firmware confirmed: Stop Motors")

    def commanded(self) -> np.ndarray:
        if self.scheduler.active or not self._needs_activation:
            return self.map.position_to_stroke(self.scheduler.target)
        return self.measured.copy() if self.measured is not None else np.zeros(3)

    # -- FSR link --------------------------------------------------------------------------------
    def on_fsr_link(self, connected: bool, why: str, now: float):
        with self._lock:
            was = self.fsr.connected
            self.fsr.connected = connected
            self.fsr.why = why
            self.fsr.last_line_at = None
            self.clock.reset()
            if connected:
                self._log(Level.INFO, f"FSR board: {why}")
            elif was:
                self._log(Level.WARN, f"FSR board: {why}; reconnecting")
            else:
                self._log_throttled(("fsr", "reopen"), Level.WARN, f"FSR board: {why}; retrying", now)

    def on_fsr_fault(self, fault, now: float):
        with self._lock:
            self.count_rejected(self.fsr, fault.fault, f"{fault.fault.value} ({fault.detail})", now)

    def on_fsr_line(self, line: str, now: float) -> tuple[TactileSample | None, bool]:
        """The tactile sample to publish (or None), and whether a drop was detected just now."""
        with self._lock:
            try:
                item = fsr_board.parse_line(line)
            except LineRejected as exc:
                self.count_rejected(self.fsr, exc.fault, str(exc), now)
                return None, False
            if isinstance(item, fsr_board.FsrBanner):
                self._fsr_protocol_ok = item.version == fsr_board.PROTOCOL_VERSION
                self.clock.reset()
                level = Level.INFO if self._fsr_protocol_ok else Level.ERROR
                self._log(level, f"FSR board: banner v{item.version} {item.settings}"
                          + ("" if self._fsr_protocol_ok else
                             f"; this driver speaks v{fsr_board.PROTOCOL_VERSION}: flash "
                             "firmware/fsr_board/fsr_board.ino; readings ignored"))
                return None, False
            if isinstance(item, fsr_board.FsrInfo):
                self._log(Level.DEBUG, f"FSR board: {item.text}")
                return None, False
            if not self._fsr_protocol_ok:
                return None, False
            self.fsr.last_line_at = now
            force = self.calibration.counts_to_newtons(item.counts)
            valid = item.counts < self.config.fsr_saturation_counts
            self.last_force = force
            dropped_now = self.drop.update(force, now)
            if dropped_now:
                self._log(Level.ERROR, f"DROP detected: every fingertip below {self.config.drop_force_threshold} N "
                          f"for {self.config.drop_confirm_time} s; reset_grasp refused until an operator confirms")
            outliers = self.clock.outliers
            stamp = self.clock.stamp(item.board_ms, now)
            if self.clock.outliers != outliers:
                self._log_throttled(("fsr", "clock outlier"), Level.WARN,
                                    f"FSR board: a line's time {item.board_ms} ms is ahead of the board clock's "
                                    f"estimate by more than {self.clock.gate_s} s; stamped from the estimate", now)
            return TactileSample(stamp, force, item.counts.copy(), valid), dropped_now

    # -- commands --------------------------------------------------------------------------------
    def on_command(self, stroke, now: float) -> CommandVerdict:
        with self._lock:
            s = np.asarray(stroke, dtype=float)
            if s.shape != (3,):
                verdict = CommandVerdict.REJECTED_SHAPE
            elif not np.all(np.isfinite(s)):
                verdict = CommandVerdict.REJECTED_NOT_FINITE
            elif np.any((s < 0.0) | (s > 1.0)):
                verdict = CommandVerdict.REJECTED_OUT_OF_RANGE
            elif self._status(now)[0] not in _FORWARDING or not self.scheduler.active:
                verdict = CommandVerdict.HELD
            else:
                self.scheduler.set_target(self.map.to_position(s))
                return CommandVerdict.FORWARDED
            kept = np.round(self.commanded(), 3).tolist()
            level = Level.INFO if verdict is CommandVerdict.HELD else Level.WARN
            self._log_throttled(("command", verdict), level,
                                f"hand/command {verdict.value}: got {np.round(s, 4).tolist()}, keeping {kept}", now)
            return verdict

    # -- periodic --------------------------------------------------------------------------------
    def tick(self, now: float) -> list[str]:
        """Called every command period: hand-shake progress, watchdogs, at most one finger line."""
        with self._lock:
            out, events = self.session.tick(now) if self.hand.connected else ([], [])
            for event in events:
                self._on_session_event(event, now)
            out = list(out)
            if (self.session.streaming and self.fault is None and self.hand.last_line_at is not None
                    and now - self.hand.last_line_at >= self.config.fault_timeout):
                self._enter_fault(f"no finger positions for {now - self.hand.last_line_at:.2f} s "
                                  f"(fault_timeout {self.config.fault_timeout} s)", now)
            if self.fault is not None:
                return out + self._estop_once(now)
            status, message = self._status(now)
            if status in _FORWARDING:
                out += self._next_finger_line(now)
            if status is HandStatus.CLOCK_FAULT:
                self._log_throttled(("status", status), Level.WARN, message, now)
            elif status is HandStatus.STALE:
                self._log_throttled(("status", status), Level.WARN, f"commands held: {message}", now)
                # positions resuming later re-activate from the measured state, not the old target
                if self.hand.last_line_at is None or now - self.hand.last_line_at >= self.config.stale_timeout:
                    self.scheduler.deactivate()
                    self._needs_activation = True
            return out

    def _next_finger_line(self, now: float) -> list[str]:
        # lines closer together than the command period would be merged by the firmware's reader
        if now - self._last_line_at < self.config.command_period:
            return []
        nxt = self.scheduler.next()
        if nxt is None:
            return []
        self._last_line_at = now
        i, p = nxt
        return [artichoke.encode_finger_command(self.map.finger_index[i], p, self.config.finger_speed)]

    def line_written(self, at: float) -> None:
        """A line left for the hand at ``at`` (host monotonic, read after the write): the next
        finger line or emergency stop is spaced from this, not from when it was decided."""
        with self._lock:
            self._last_line_at = max(self._last_line_at, at)

    def send_due(self, now: float) -> list[str]:
        """A finger line right away if one is due and the line spacing allows (called on a new
        command, so that it does not wait for the next tick)."""
        with self._lock:
            if self.fault is None and self._status(now)[0] in _FORWARDING:
                return self._next_finger_line(now)
            return []

    def _enter_fault(self, reason: str, now: float):
        if self.fault is None:
            self.fault = reason
            self.scheduler.deactivate()
            self._needs_activation = True
            self._estop_pending = True
            self._log(Level.ERROR, f"FAULT: {reason}; sending emergency stop (A5). "
                                   "Clear with reset_grasp(operator_confirmed=true) once the hand is safe")

    def _estop_once(self, now: float) -> list[str]:
        # spaced like finger lines: an A5 merged into a finger line by the firmware would be ignored
        if self._estop_pending and self.hand.connected and now - self._last_line_at >= self.config.command_period:
            self._estop_pending = False
            self.estops_sent += 1
            self._last_line_at = now
            return [artichoke.EMERGENCY_STOP]
        return []

    def shutdown_lines(self, now: float) -> tuple[float, list[str]]:
        """(delay [s] to wait first, lines): the emergency stop for shutdown, spaced from the last line."""
        with self._lock:
            self.scheduler.deactivate()
            self.estops_sent += 1
            delay = max(0.0, self.config.command_period - (now - self._last_line_at))
            self._last_line_at = now + delay
            return delay, [artichoke.EMERGENCY_STOP]

    # -- status --------------------------------------------------------------------------------
    def _status(self, now: float) -> tuple[HandStatus, str]:
        if self.fault is not None:
            return HandStatus.FAULT, self.fault
        if not self.hand.connected:
            return HandStatus.DISCONNECTED, f"hand: {self.hand.why}"
        if not self.session.streaming:
            return HandStatus.DISCONNECTED, f"hand: connected, hand-shake: {self.session.state.value}"
        age = math.inf if self.hand.last_line_at is None else now - self.hand.last_line_at
        if age >= self.config.stale_timeout:
            return HandStatus.STALE, f"hand: no finger positions for {age:.2f} s"
        if self.config.require_tactile:
            if not self.fsr.connected:
                return HandStatus.STALE, f"FSR board: {self.fsr.why}"
            fage = math.inf if self.fsr.last_line_at is None else now - self.fsr.last_line_at
            if fage >= self.config.stale_timeout:
                return HandStatus.STALE, f"FSR board: no readings for {fage:.2f} s"
        clock = self.clock.health(now) if self.fsr.connected else ""
        if clock:
            return HandStatus.CLOCK_FAULT, f"FSR board clock: {clock}"
        if self.drop.dropped:
            return HandStatus.OK, "object dropped: reset_grasp needs operator_confirmed"
        return HandStatus.OK, ""

    def status(self, now: float) -> HandSample:
        with self._lock:
            status, message = self._status(now)
            stroke = self.measured.copy() if self.measured is not None else np.zeros(3)
            return HandSample(stroke, self.commanded(), status, message)

    # -- reset grasp ---------------------------------------------------------------------------
    def configure_grasp(self, grasp_stroke) -> None:
        """A known hold stroke (fixed rig): bounds from it now; reset_grasp then returns there."""
        with self._lock:
            self._register(np.asarray(grasp_stroke, dtype=float))

    def _register(self, hold_stroke):
        """Register a grasp from the strokes that hold the object (as sim_hand's model does).

        On the rig the operator closes the hand firmly on the object, so the measured strokes are
        the hold; the contact (where the fingertips first touch, the lower bound that keeps the
        fingers from ever opening past the object) is taken ``hold_margin`` before it, and the
        closing range above contact is ``stroke_span``, as in sim_hand's presets.
        """
        self.grasp_stroke = np.clip(hold_stroke, 0.0, 1.0)
        contact = np.clip(self.grasp_stroke - self.config.hold_margin, 0.0, 1.0)
        self.bounds = (contact, np.minimum(contact + self.config.stroke_span, 1.0))

    def reset_grasp(self, operator_confirmed: bool, now: float) -> tuple[ResetOutcome, str]:
        with self._lock:
            if self.drop.dropped and not operator_confirmed:
                return ResetOutcome.REFUSED_DROPPED, (
                    "the object was dropped: put it back in the hand, then call again with operator_confirmed=true")
            if self.fault is not None and not operator_confirmed:
                return ResetOutcome.REFUSED_FAULT, (
                    f"driver in fault ({self.fault}): make the hand safe, then call with operator_confirmed=true")
            fresh = (self.session.streaming and self.hand.last_line_at is not None
                     and now - self.hand.last_line_at < self.config.stale_timeout)
            if not fresh or self.measured is None:
                return ResetOutcome.REFUSED_NOT_READY, f"no fresh finger positions ({self._status(now)[1]})"
            if operator_confirmed or self.grasp_stroke is None:
                # bounds registered with a finger off the object would let the policy open the hand
                force = self.last_force
                fresh_tactile = self.fsr.last_line_at is not None and \
                    now - self.fsr.last_line_at < self.config.stale_timeout
                if not fresh_tactile or force is None or np.any(force < self.config.drop_force_threshold):
                    shown = "no fresh readings" if not fresh_tactile or force is None else \
                        f"forces {np.round(force, 2).tolist()} N"
                    return ResetOutcome.REFUSED_NO_CONTACT, (
                        f"cannot register a grasp: {shown}; close the hand on the object until every "
                        f"fingertip reads at least {self.config.drop_force_threshold} N, then call again")
                self.fault = None
                self._estop_pending = False
                self._register(self.measured)
                self.scheduler.activate(self.measured_position)
                self._needs_activation = False
                self.drop.arm()
                msg = f"grasp registered at the measured strokes {np.round(self.grasp_stroke, 3).tolist()}"
                self._log(Level.INFO, f"reset_grasp: {msg}")
                return ResetOutcome.REGISTERED, msg
            self.scheduler.set_target(self.map.to_position(self.grasp_stroke))
            self.drop.arm()
            msg = f"returning to the registered grasp {np.round(self.grasp_stroke, 3).tolist()}"
            self._log(Level.INFO, f"reset_grasp: {msg}")
            return ResetOutcome.RETURNING, msg
