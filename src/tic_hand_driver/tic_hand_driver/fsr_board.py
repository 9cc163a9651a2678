"""Parser for the lines of our FSR board sketch (firmware/fsr_board/fsr_board.ino), protocol v1.

The sketch (Arduino Uno, 115200 baud, newline-terminated ASCII) prints:

    # tic_fsr_board v1 channels=3 rate_hz=200 adc_bits=10        banner, once after reset
    # <any text>                                                  other information lines
    123456,512,0,1023*5A                                          data: t_ms,a0,a1,a2*CS

t_ms is the board's millis() (uint32, wraps after 49.7 days); a0..a2 are 10-bit readings of the
thumb, index and middle sensors; CS is two hex digits, the XOR of every byte before the '*'
(the NMEA 0183 rule), so that a corrupted digit is caught rather than turned into a wrong force.

Pure module: no ROS, no pyserial.
"""

from __future__ import annotations

import re
from dataclasses import dataclass

import numpy as np

from .protocol import LineFault, LineRejected

PROTOCOL_VERSION = 1
N_CHANNELS = 3
ADC_MAX_COUNTS = 1023
DEFAULT_BAUD = 115200      # 200 lines/s of ~22 bytes need ~44 kbit/s: 38400 would not keep up
BOARD_CLOCK_WRAP_MS = 1 << 32

_BANNER = re.compile(r"^# tic_fsr_board v(?P<version>\d+)(?P<rest>.*)$")
_KEYVAL = re.compile(r"(\w+)=([\w.]+)")


@dataclass(frozen=True)
class FsrSample:
    board_ms: int              # board millis() at the reading
    counts: np.ndarray         # (3,) int ADC counts, thumb/index/middle


@dataclass(frozen=True)
class FsrBanner:
    version: int
    settings: dict             # e.g. {"channels": "3", "rate_hz": "200", "adc_bits": "10"}


@dataclass(frozen=True)
class FsrInfo:
    text: str                  # a '#' line other than the banner


def checksum(payload: str) -> int:
    """XOR of the payload's bytes (everything before the '*')."""
    value = 0
    for byte in payload.encode("ascii"):
        value ^= byte
    return value


def format_sample(board_ms: int, counts) -> str:
    """The line the sketch prints for one sample (used by emulators and tests)."""
    payload = f"{int(board_ms) % BOARD_CLOCK_WRAP_MS}," + ",".join(str(int(c)) for c in counts)
    return f"{payload}*{checksum(payload):02X}"


def parse_line(line: str) -> FsrSample | FsrBanner | FsrInfo:
    """Parse one line (without its newline). Raises LineRejected for anything malformed."""
    line = line.strip()
    if line.startswith("#"):
        m = _BANNER.match(line)
        if m:
            return FsrBanner(int(m["version"]), dict(_KEYVAL.findall(m["rest"])))
        return FsrInfo(line[1:].strip())
    payload, star, cs = line.partition("*")
    if not star:
        raise LineRejected(LineFault.MISSING_CHECKSUM, line, "expected t_ms,a0,a1,a2*CS")
    try:
        sent = int(cs, 16)
    except ValueError:
        raise LineRejected(LineFault.BAD_CHECKSUM, line, f"checksum {cs!r} is not hex") from None
    if len(cs) != 2 or sent != checksum(payload):
        raise LineRejected(LineFault.BAD_CHECKSUM, line, f"got {cs}, computed {checksum(payload):02X}")
    fields = payload.split(",")
    if len(fields) != 1 + N_CHANNELS:
        raise LineRejected(LineFault.WRONG_FIELD_COUNT, line, f"{len(fields)} fields, expected {1 + N_CHANNELS}")
    if not all(f.isdigit() for f in fields):
        raise LineRejected(LineFault.NOT_A_NUMBER, line)
    values = [int(f) for f in fields]
    if values[0] >= BOARD_CLOCK_WRAP_MS or any(v > ADC_MAX_COUNTS for v in values[1:]):
        raise LineRejected(LineFault.OUT_OF_RANGE, line, f"counts must be 0..{ADC_MAX_COUNTS}")
    return FsrSample(values[0], np.array(values[1:], dtype=np.int64))


class BoardClock:
    """Maps the board's millis() to host time [s] for sample stamps, robustly.

    offset = host_receive_time - board_time is the clock difference plus the transport delay; the
    least-delayed samples lie on a lower envelope, a line offset(board) = a + rate * board whose
    slope is the board clock's rate error (the Uno's ceramic resonator is good to about 0.5 %).
    The envelope is estimated from the minimum offset in each ``bin_s`` of board time (minima
    remove the transport delay): its slope by a Theil-Sen fit through the minima of the last
    ``window_s`` (the median of pairwise slopes: a few bad bins cannot move it), its level at a
    low quantile of the last ``level_window_s`` (whole bins delayed under load do not lift it).
    Stamps are board_time + envelope, and never after the sample's arrival.

    Outliers: a sample whose offset lies more than ``gate_s`` below the envelope claims to have
    been taken in the future (a corrupted but checksum-valid time, a glitch): it is stamped from
    the envelope and not used to estimate it. ``resync_after`` outliers in a row mean the board
    clock stepped: the estimate starts over. A jump backwards that is not a millis() wrap means the
    board was reset (more than ``reset_jump_s``) or its clock stepped back (more than
    ``step_back_s``): the estimate starts over too, from this very sample. A step back cannot wait
    for a run of outliers as a forward step does: its samples lie *above* the envelope, where late
    arrivals under load lie too, so the gate cannot see them, and every one of them would be stamped
    early by the size of the step (a 300 ms step: 382 samples stamped 300 ms early, the reflex stale,
    the fault only 3.3 s later when the level caught up). millis() never runs backwards, so the
    first line after the step tells it; re-anchored there, the next stamps are at most that line's
    transport delay early. A backward jump within ``step_back_s`` (board-time jitter) is left alone:
    its samples are stamped at most that much early.

    ``health(now)`` says whether the clock can be trusted: a rate error beyond ``max_rate_error``
    (judged once the fit spans half the window), a step forward or back (resync) or more than ``max_outliers``
    future lines within ``fault_hold_s`` are a clock fault (stamps are still the best estimate,
    never later than arrival).
    """

    def __init__(self, window_s: float = 10.0, level_window_s: float = 2.0, bin_s: float = 0.1,
                 gate_s: float = 0.05, max_rate_error: float = 0.01, resync_after: int = 20,
                 reset_jump_s: float = 1.0, min_rate_span_s: float = 1.0, max_outliers: int = 2,
                 fault_hold_s: float = 0.9, step_back_s: float = 0.045):
        self.window_s = window_s
        self.level_window_s = level_window_s
        self.bin_s = bin_s
        self.gate_s = gate_s
        self.max_rate_error = max_rate_error
        self.resync_after = resync_after
        self.reset_jump_s = reset_jump_s
        # a step back of S shows as a backward jump of S minus one sample period (5 ms at 200 Hz):
        # 45 ms catches every step of more than 50 ms (the bound on early stamps, = gate_s), and
        # stays above the backward jumps of board times jittering by +-20 ms (at most 40 - 5 ms)
        self.step_back_s = step_back_s
        self.min_rate_span_s = min_rate_span_s
        self.max_outliers = max_outliers
        # a step or a run of future lines is a fault for this long after the last one: back to OK
        # within 1 s of valid data, like every other serial fault
        self.fault_hold_s = fault_hold_s
        self.resets = 0            # board reboots seen
        self.resyncs = 0           # clock steps, forward or back (the estimate started over)
        self.steps_back = 0        # of them, steps back (detected at the first line after the step)
        self.outliers = 0          # samples rejected by the gate, in total
        self._wraps = 0
        self._last_board_ms = None
        self._last_good_s = None                       # board time of the last line not gated out
        self._events: list[tuple[float, str]] = []     # (host time, what) of recent clock problems
        self._clear_estimate()

    def _clear_estimate(self):
        self._bins: list[tuple[float, float]] = []     # closed bins: (board_s of the minimum, min offset)
        self._bin_start = None                         # board_s where the open bin began
        self._bin_min: tuple[float, float] | None = None
        self._model: tuple[float, float, float] | None = None    # (x_ref, a, rate)
        self._run_min = None                           # before the first closed bin: running minimum
        self._consecutive_outliers = 0

    def reset(self):
        self._last_board_ms = None
        self._last_good_s = None
        self._wraps = 0
        self._clear_estimate()

    @property
    def rate_error(self) -> float:
        """Fitted board clock rate error [s/s] (positive: the board clock runs slow); 0 before a fit."""
        return self._model[2] if self._model is not None else 0.0

    def _predict(self, board_s: float) -> float | None:
        if self._model is not None:
            x_ref, a, rate = self._model
            return a + rate * (board_s - x_ref)
        return self._run_min

    def _fit(self):
        xs = np.array([b[0] for b in self._bins])
        ys = np.array([b[1] for b in self._bins])
        # rate: pairs of bins at least min_rate_span_s apart, so that a delay step under load (a
        # second of late reads) tilts few pairs; the median of their slopes ignores those
        i, j = np.triu_indices(len(xs), 1)
        dx = xs[j] - xs[i]
        keep = dx >= self.min_rate_span_s
        rate = float(np.median((ys[j] - ys[i])[keep] / dx[keep])) if np.any(keep) else 0.0
        x_ref = float(xs[-1])
        # level: over the recent bins only, at a low quantile, not the median: under load whole bins
        # arrive late (their minima rise), never early, and the envelope is the least-delayed samples
        recent = xs >= x_ref - self.level_window_s
        # ("higher": with 2-4 bins a single bin below the others, e.g. a future line that came
        # before the gate had a reference, is passed over)
        self._model = (x_ref, float(np.percentile((ys - rate * (xs - x_ref))[recent], 20, method="higher")), rate)

    def _add(self, board_s: float, offset: float):
        if self._bin_start is None:
            self._bin_start = board_s
        if board_s - self._bin_start >= self.bin_s:
            self._bins.append(self._bin_min)
            self._bins = [b for b in self._bins if board_s - b[0] <= self.window_s]
            self._bin_start, self._bin_min = board_s, None
            if self._bins:
                self._fit()
            else:                                      # a gap longer than the window: start over
                self._model = self._run_min = None
        if self._bin_min is None or offset < self._bin_min[1]:
            self._bin_min = (board_s, offset)
        if self._model is None:
            self._run_min = offset if self._run_min is None else min(self._run_min, offset)

    def _event(self, host_time: float, what: str):
        self._events.append((host_time, what))
        self._events = [e for e in self._events if host_time - e[0] <= self.fault_hold_s]

    def stamp(self, board_ms: int, host_time: float) -> float:
        if self._last_board_ms is not None and board_ms < self._last_board_ms:
            back_ms = self._last_board_ms - board_ms
            if back_ms > BOARD_CLOCK_WRAP_MS // 2:
                self._wraps += 1                      # millis() rolled over
            elif back_ms > self.reset_jump_s * 1000.0:
                self.resets += 1                      # board rebooted: old offset is meaningless
                self.reset()
                # A reboot announces itself with its banner, on which the driver resets this clock
                # first, so this line would not see the jump. Without one the clock stepped back by
                # more than reset_jump_s, or the banner was lost: the host was not told either way,
                # so it is a clock fault as a smaller step is (before, a 5 s step went unflagged).
                self._event(host_time, f"the board clock stepped back {back_ms / 1000.0:.3f} s with no "
                                       "banner (a step, or a reboot whose banner was lost)")
        self._last_board_ms = board_ms
        board_s = (board_ms + self._wraps * BOARD_CLOCK_WRAP_MS) / 1000.0
        # compared with the last line the gate let through: the line after a future outlier is
        # "back" from it, and that is the outlier's return, not a step
        if self._last_good_s is not None and self._last_good_s - board_s > self.step_back_s:
            # the board clock stepped back: start over from this line (see the class docstring)
            self.resyncs += 1
            self.steps_back += 1
            self._event(host_time, f"the board clock stepped back (a line {self._last_good_s - board_s:.3f} s "
                                   "before the previous one)")
            self._clear_estimate()
        offset = host_time - board_s
        predicted = self._predict(board_s)
        if predicted is not None and self._model is not None and offset < predicted - self.gate_s:
            self.outliers += 1
            self._consecutive_outliers += 1
            if self._consecutive_outliers < self.resync_after:
                self._event(host_time, f"a line stamped {predicted - offset:.3f} s in the future")
                return min(board_s + predicted, host_time)
            # not a glitch: the board clock stepped; start over from these samples
            self.resyncs += 1
            self._event(host_time, f"the board clock stepped by {predicted - offset:.3f} s")
            self._clear_estimate()
            predicted = None
        self._consecutive_outliers = 0
        self._last_good_s = board_s
        self._add(board_s, offset)
        predicted = self._predict(board_s)
        return min(board_s + predicted, host_time)   # a sample is never stamped after its arrival

    def health(self, now: float) -> str:
        """"" when the clock is trusted, else what is wrong with it (one line)."""
        # a rate is only judged over half the window: a short history with a delay step looks tilted
        span = self._bins[-1][0] - self._bins[0][0] if len(self._bins) > 1 else 0.0
        if self._model is not None and span >= 0.5 * self.window_s and abs(self._model[2]) > self.max_rate_error:
            return (f"board clock runs {self._model[2] * 100:+.2f} % off the host's (allowed "
                    f"{self.max_rate_error * 100:.1f} %); stamps follow the fitted rate")
        recent = [what for t, what in self._events if now - t <= self.fault_hold_s]
        steps = [w for w in recent if "stepped" in w]
        if steps:
            return f"{steps[-1]} (estimate restarted)"
        if len(recent) > self.max_outliers:
            return f"{len(recent)} lines in {self.fault_hold_s:.1f} s with a time in the future, e.g. {recent[-1]}"
        return ""
