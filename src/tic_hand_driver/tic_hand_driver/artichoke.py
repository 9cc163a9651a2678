"""Codec and session logic for the Openbionics Artichoke firmware (ADA hand, ATmega2560 "Almond" board).

Facts this module relies on (Artichoke V1.1 with FingerLib, read from Open Bionics' published sources):

* Serial at 38400 baud, ASCII. Replies end with "\\r\\n" (Arduino ``println``); we strip the "\\r".
* The firmware treats everything that is in its receive buffer at once as ONE command: it reads
  bytes while any are available (1 ms apart) and then parses the whole buffer. Two command lines
  written back to back are merged and only the first letter codes are honoured. Commands must
  therefore be written one line at a time with a gap (``CommandScheduler`` + the driver's period).
* Each received command is echoed (a blank line, then the command text).
* ``A0`` TOGGLES demo mode and replies "Demo mode toggled ON|OFF"; demo mode is on at first boot
  (the banner then says "Start up demo mode ON") and while a demo cycle runs, serial commands are
  only read at the end of the cycle (several seconds).
* ``A10`` TOGGLES research mode 0 and replies "Research mode 1 toggled ON|OFF" (sic); while it is on,
  every loop prints the five finger positions ``p0,p1,p2,p3,p4`` (FingerLib ``readPos``, the
  actuator potentiometer, 10-bit counts 0-1023).
* Mode flags are stored in EEPROM, so the modes at boot are whatever they were last time: the
  session reads the banner (or the "?" help text, whose last lines name the active modes) before
  toggling anything, and it never sends a toggle twice without having seen the reply.
* ``F<n> P<p> S<s>``: finger n (0-4: thumb, index, middle, ring, little) to position p (0-100) at
  speed s (0-255). p maps to 0-1023 counts (``map(p, 0, 100, 0, 1023)``) and FingerLib then limits
  the target to its travel 50-973 counts, i.e. about p = 5 to 95. Reply: "Finger n", "Direction ...",
  "Stop Position p", "Speed s".
* ``A5``: emergency stop of all motors, reply "Stop Motors".
* Opening the USB port resets the board (DTR), so every connection starts with the banner.

Pure module: no ROS, no pyserial.
"""

from __future__ import annotations

import enum
import math
import re
from dataclasses import dataclass

import numpy as np

from .protocol import LineFault, LineRejected

DEFAULT_BAUD = 38400
N_FIRMWARE_FINGERS = 5
POSITION_COMMAND_MAX = 100           # P range of the F command: 0..100
SPEED_MAX = 255                      # S range: 0..255 (FingerLib MAX_FINGER_SPEED)
RAW_POSITION_MAX = 1023              # readPos(): 10-bit potentiometer counts
FINGERLIB_MIN_POS = 50               # FingerLib limits the target to [50, 973] counts (ATmega2560)
FINGERLIB_MAX_POS = 973
# The P values whose target lies inside FingerLib's travel: ceil(50*100/1023) .. floor(973*100/1023).
REACHABLE_P_MIN = math.ceil(FINGERLIB_MIN_POS * POSITION_COMMAND_MAX / RAW_POSITION_MAX)   # 5
REACHABLE_P_MAX = math.floor(FINGERLIB_MAX_POS * POSITION_COMMAND_MAX / RAW_POSITION_MAX)  # 95

DEMO_TOGGLE = "A0"
RESEARCH_TOGGLE = "A10"
EMERGENCY_STOP = "A5"
HELP = "?"


# -- received lines ---------------------------------------------------------------------------------

class Reply(enum.Enum):
    """Text lines of the firmware that the session acts on."""
    BANNER = enum.auto()              # "Open Bionics - Artichoke V1.10"
    STARTUP_DEMO_ON = enum.auto()     # "Start up demo mode ON"
    DEMO_TOGGLED = enum.auto()        # "Demo mode toggled ON|OFF"          (.on)
    RESEARCH_TOGGLED = enum.auto()    # "Research mode 1 toggled ON|OFF"    (.on)
    MOTORS_STOPPED = enum.auto()      # "Stop Motors"
    HELP_END = enum.auto()            # last fixed line of the "?" help text
    DEMO_ACTIVE = enum.auto()         # help text: "Demo mode, enter 'A0' to disable this mode"
    RESEARCH_ACTIVE = enum.auto()     # help text: "Research mode 0, enter 'A10' to disable this mode"
    FINGER_ACK = enum.auto()          # "Finger n"                            (.value)
    OTHER = enum.auto()               # any other text (echoes, instructions, settings)


@dataclass(frozen=True)
class PositionSample:
    raw: np.ndarray                   # (5,) int counts 0..1023, firmware finger order


@dataclass(frozen=True)
class TextLine:
    kind: Reply
    text: str
    on: bool | None = None            # for the toggles
    value: int | None = None          # for FINGER_ACK


_CSV_LIKE = re.compile(r"^[\d\s,.+-]+$")
_TEXT_RULES = [
    (re.compile(r"^Open Bionics - Artichoke V"), Reply.BANNER),
    (re.compile(r"^Start up demo mode ON"), Reply.STARTUP_DEMO_ON),
    (re.compile(r"^Demo mode toggled (ON|OFF)"), Reply.DEMO_TOGGLED),
    (re.compile(r"^Research mode 1 toggled (ON|OFF)"), Reply.RESEARCH_TOGGLED),
    (re.compile(r"^Stop Motors"), Reply.MOTORS_STOPPED),
    (re.compile(r"^F0 O S200\s+Thumb Open at speed 200"), Reply.HELP_END),
    (re.compile(r"^Demo mode, enter 'A0'"), Reply.DEMO_ACTIVE),
    (re.compile(r"^Research mode 0, enter 'A10'"), Reply.RESEARCH_ACTIVE),
    (re.compile(r"^Finger (\d+)\s*$"), Reply.FINGER_ACK),
]


def parse_line(line: str) -> PositionSample | TextLine:
    """Classify one received line (newline already removed).

    A line made only of digits and commas is a research-mode position sample and must have five
    integer fields in 0..1023, else LineRejected. Anything else is text.
    """
    text = line.strip()
    if text and _CSV_LIKE.match(text) and "," in text:
        fields = [f.strip() for f in text.split(",")]
        if len(fields) != N_FIRMWARE_FINGERS:
            raise LineRejected(LineFault.WRONG_FIELD_COUNT, line,
                               f"{len(fields)} positions, expected {N_FIRMWARE_FINGERS}")
        if not all(f.isdigit() for f in fields):
            raise LineRejected(LineFault.NOT_A_NUMBER, line)
        values = [int(f) for f in fields]
        # checked on Python ints, before numpy: a 20-digit field would overflow int64 (OverflowError)
        if any(v > RAW_POSITION_MAX for v in values):
            raise LineRejected(LineFault.OUT_OF_RANGE, line, f"positions must be 0..{RAW_POSITION_MAX}")
        return PositionSample(np.array(values, dtype=np.int64))
    for pattern, kind in _TEXT_RULES:
        m = pattern.match(text)
        if m:
            if kind in (Reply.DEMO_TOGGLED, Reply.RESEARCH_TOGGLED):
                return TextLine(kind, text, on=(m.group(1) == "ON"))
            if kind is Reply.FINGER_ACK:
                return TextLine(kind, text, value=int(m.group(1)))
            return TextLine(kind, text)
    return TextLine(Reply.OTHER, text)


# -- commands -------------------------------------------------------------------------------------

def encode_finger_command(finger: int, position: int, speed: int) -> str:
    """``F<finger> P<position> S<speed>``; raises ValueError rather than send anything out of range."""
    for name, value, hi in (("finger", finger, N_FIRMWARE_FINGERS - 1), ("position", position, POSITION_COMMAND_MAX),
                            ("speed", speed, SPEED_MAX)):
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or not 0 <= value <= hi:
            raise ValueError(f"Artichoke {name} must be an integer in 0..{hi}, got {value!r}")
    return f"F{int(finger)} P{int(position)} S{int(speed)}"


class StrokeMap:
    """Strokes [0, 1] of thumb/index/middle <-> firmware finger indices and units.

    finger_index[i]: firmware finger (0-4) driving our finger i. open_position[i] /
    closed_position[i]: the F-command P (0-100) that stroke 0 / stroke 1 maps to; both must lie in
    the reachable 5..95 so that every stroke in [0, 1] gives a target FingerLib does not clip
    (swap them for an actuator mounted the other way round).
    """

    def __init__(self, finger_index=(0, 1, 2), open_position=(10.0, 10.0, 10.0),
                 closed_position=(90.0, 90.0, 90.0)):
        self.finger_index = tuple(int(i) for i in finger_index)
        self.open_position = np.asarray(open_position, dtype=float)
        self.closed_position = np.asarray(closed_position, dtype=float)
        if len(self.finger_index) != 3 or len(set(self.finger_index)) != 3 or \
                not all(0 <= i < N_FIRMWARE_FINGERS for i in self.finger_index):
            raise ValueError(f"finger_map must be 3 distinct firmware fingers in 0..4, got {list(finger_index)}")
        for name, arr in (("open_position", self.open_position), ("closed_position", self.closed_position)):
            if arr.shape != (3,) or not np.all((arr >= REACHABLE_P_MIN) & (arr <= REACHABLE_P_MAX)):
                raise ValueError(f"{name} must be 3 values in {REACHABLE_P_MIN}..{REACHABLE_P_MAX} "
                                 f"(FingerLib's reachable travel), got {arr.tolist()}")
        if np.any(np.abs(self.closed_position - self.open_position) < 1.0):
            raise ValueError(f"open_position {self.open_position.tolist()} and closed_position "
                             f"{self.closed_position.tolist()} must differ by at least 1 per finger")

    def to_position(self, stroke) -> np.ndarray:
        """Integer P per finger for strokes in [0, 1] (clipped there first: never out of range)."""
        s = np.asarray(stroke, dtype=float)
        if s.shape != (3,) or not np.all(np.isfinite(s)):
            raise ValueError(f"strokes must be 3 finite numbers, got {s.tolist()}")
        s = np.clip(s, 0.0, 1.0)
        p = np.rint(self.open_position + s * (self.closed_position - self.open_position)).astype(np.int64)
        return np.clip(p, REACHABLE_P_MIN, REACHABLE_P_MAX)

    def position_to_stroke(self, position) -> np.ndarray:
        return (np.asarray(position, dtype=float) - self.open_position) / (self.closed_position - self.open_position)

    def raw_to_stroke(self, raw5) -> np.ndarray:
        """Measured strokes of our three fingers from a research-mode sample (5 raw counts).

        raw counts -> P equivalent (inverse of the firmware's map) -> stroke; not clipped, so a
        finger outside its configured travel shows as < 0 or > 1.
        """
        raw = np.asarray(raw5, dtype=float)[list(self.finger_index)]
        return self.position_to_stroke(raw * POSITION_COMMAND_MAX / RAW_POSITION_MAX)

    def raw_to_position(self, raw5) -> np.ndarray:
        raw = np.asarray(raw5, dtype=float)[list(self.finger_index)]
        return np.clip(np.rint(raw * POSITION_COMMAND_MAX / RAW_POSITION_MAX), REACHABLE_P_MIN,
                       REACHABLE_P_MAX).astype(np.int64)


class CommandScheduler:
    """Which finger line to write next, one per call (the firmware reads one command at a time).

    Targets are integer P per finger; a finger is due when its target differs from the last value
    sent by more than ``deadband`` (or was never sent). Of the due fingers, the one with the
    largest error goes first, so a large move is not starved by small corrections elsewhere.
    """

    def __init__(self, n_fingers: int = 3, deadband: int = 0):
        self.deadband = deadband
        self.target = np.zeros(n_fingers, dtype=np.int64)
        self.sent = np.full(n_fingers, -1, dtype=np.int64)     # -1: nothing sent since activation
        self.active = False

    def activate(self, position) -> None:
        """Start from the measured position: the first lines sent hold the fingers where they are."""
        self.target = np.asarray(position, dtype=np.int64).copy()
        self.sent[:] = -1
        self.active = True

    def deactivate(self) -> None:
        self.active = False

    def set_target(self, position) -> None:
        self.target = np.asarray(position, dtype=np.int64).copy()

    def next(self) -> tuple[int, int] | None:
        """(finger i of ours, P) to send now, or None; marks it as sent."""
        if not self.active:
            return None
        error = np.where(self.sent < 0, np.iinfo(np.int64).max, np.abs(self.target - self.sent))
        i = int(np.argmax(error))
        if self.sent[i] >= 0 and error[i] <= self.deadband:
            return None
        self.sent[i] = self.target[i]
        return i, int(self.target[i])


# -- connection session -----------------------------------------------------------------------------

class SessionState(enum.Enum):
    WAIT_BANNER = "waiting for the firmware banner"
    QUERY_MODES = "asking the firmware for its modes ('?')"
    LEAVE_DEMO = "leaving demo mode (A0)"
    ENTER_RESEARCH = "entering research mode (A10)"
    STREAMING = "streaming positions"
    FAILED = "hand-shake failed"


class SessionEvent(enum.Enum):
    STREAMING_STARTED = "research mode on, positions streaming"
    FIRMWARE_RESTARTED = "banner seen while streaming: the firmware restarted"
    HANDSHAKE_FAILED = "hand-shake failed"
    MOTORS_STOPPED = "firmware confirmed the emergency stop"


class ArtichokeSession:
    """Brings a freshly opened connection to research mode without toggling blindly.

    Feed every parsed line with ``on_line`` and call ``tick`` periodically; both return the lines
    to write (a list) and the session's events. Times are host seconds (monotonic).
    """

    def __init__(self, banner_timeout: float = 3.0, quiet_time: float = 0.3, reply_timeout: float = 15.0,
                 min_samples_for_research: int = 3):
        self.banner_timeout = banner_timeout          # the Mega's bootloader waits ~1-2 s after a reset
        self.quiet_time = quiet_time                  # start-up text is over after this long without a line
        self.reply_timeout = reply_timeout            # a demo cycle must end before a reply comes
        self.min_samples_for_research = min_samples_for_research
        self.state = SessionState.WAIT_BANNER
        self.reason = ""
        self._reset_flags(0.0)

    def _reset_flags(self, now: float):
        self.banner_seen = False
        self.demo_on = False
        self.research_samples = 0
        self._last_line_at = now
        self._deadline = now + self.banner_timeout
        self._help_end_at = None

    def start(self, now: float) -> None:
        self.state = SessionState.WAIT_BANNER
        self.reason = ""
        self._reset_flags(now)

    @property
    def streaming(self) -> bool:
        return self.state is SessionState.STREAMING

    def on_line(self, item, now: float):
        out, events = [], []
        self._last_line_at = now
        is_sample = isinstance(item, PositionSample)
        kind = None if is_sample else item.kind
        if self.state is SessionState.FAILED:
            # the firmware answers again (it was busy in a demo cycle, rebooting, unpowered): start
            # the hand-shake over from this line; the driver's fault stays latched until an operator
            # confirms (ArtichokeSession only says the link is usable again)
            self.start(now)
        if self.state is SessionState.STREAMING:
            if kind is Reply.BANNER:
                events.append(SessionEvent.FIRMWARE_RESTARTED)
                self.start(now)
                self.banner_seen = True
            elif kind is Reply.MOTORS_STOPPED:
                events.append(SessionEvent.MOTORS_STOPPED)
            return out, events
        if is_sample:
            self.research_samples += 1
        elif kind is Reply.BANNER:
            self.banner_seen = True
        elif kind in (Reply.STARTUP_DEMO_ON, Reply.DEMO_ACTIVE):
            self.demo_on = True
        elif kind is Reply.HELP_END:
            self._help_end_at = now
        if self.state is SessionState.LEAVE_DEMO and kind is Reply.DEMO_TOGGLED:
            if item.on:                      # it was off after all: the reply tells us, so toggle back
                out.append(DEMO_TOGGLE)
                self._deadline = now + self.reply_timeout
            else:
                self.demo_on = False
                out += self._enter_research(now, events)
        elif self.state is SessionState.ENTER_RESEARCH:
            if kind is Reply.RESEARCH_TOGGLED:
                if item.on:
                    self.research_samples = 0
                    self._deadline = now + self.reply_timeout
                else:                        # it had been on: toggle once more, now knowingly
                    out.append(RESEARCH_TOGGLE)
                    self._deadline = now + self.reply_timeout
            elif is_sample and self.research_samples >= 1:
                self.state = SessionState.STREAMING
                events.append(SessionEvent.STREAMING_STARTED)
        return out, events

    def tick(self, now: float):
        out, events = [], []
        if self.state is SessionState.WAIT_BANNER:
            quiet = now - self._last_line_at >= self.quiet_time
            if self.research_samples >= self.min_samples_for_research and (self.banner_seen or quiet):
                out += self._decide(now, events)
            elif self.banner_seen and quiet:
                out += self._decide(now, events)
            elif now >= self._deadline:
                # no banner (the port did not reset the board): ask, since toggling blind could turn modes on
                self.state = SessionState.QUERY_MODES
                self._deadline = now + self.reply_timeout
                out.append(HELP)
        elif self.state is SessionState.QUERY_MODES:
            if self._help_end_at is not None and now - self._help_end_at >= self.quiet_time:
                out += self._decide(now, events)
            elif now >= self._deadline:
                self._fail(f"no reply to '?' within {self.reply_timeout:.1f} s: is this the Artichoke "
                           f"firmware at {DEFAULT_BAUD} baud?", events, now)
        elif self.state in (SessionState.LEAVE_DEMO, SessionState.ENTER_RESEARCH) and now >= self._deadline:
            self._fail(f"no reply while {self.state.value} within {self.reply_timeout:.1f} s", events, now)
        elif self.state is SessionState.FAILED and now >= self._deadline:
            # keep asking: a silent firmware only speaks when spoken to, and '?' toggles nothing
            self._deadline = now + self.reply_timeout
            out.append(HELP)
        return out, events

    def _decide(self, now, events):
        if self.demo_on:
            self.state = SessionState.LEAVE_DEMO
            self._deadline = now + self.reply_timeout
            return [DEMO_TOGGLE]
        return self._enter_research(now, events)

    def _enter_research(self, now, events):
        if self.research_samples >= self.min_samples_for_research:
            self.state = SessionState.STREAMING
            events.append(SessionEvent.STREAMING_STARTED)
            return []
        self.state = SessionState.ENTER_RESEARCH
        self.research_samples = 0
        self._deadline = now + self.reply_timeout
        return [RESEARCH_TOGGLE]

    def _fail(self, reason, events, now):
        self.state = SessionState.FAILED
        self.reason = reason
        self._deadline = now + self.reply_timeout   # when to ask again ('?')
        events.append(SessionEvent.HANDSHAKE_FAILED)
