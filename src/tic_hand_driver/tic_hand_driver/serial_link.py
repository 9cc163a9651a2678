"""A newline-terminated ASCII serial link: line assembly, bad-byte handling, reconnect with backoff.

``LineAssembler`` is pure (bytes in, lines and faults out) and tested on its own. ``SerialLink``
runs one reader thread per port over pyserial: it opens the port, feeds the assembler, hands each
line to a callback with its arrival time, and when the port fails (unplugged, the USB device
vanished) it closes it and retries with exponential backoff until it reappears. The callbacks run
on the reader thread; they must be quick and thread-safe.
"""

from __future__ import annotations

import enum
import logging
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass

import serial

from .protocol import LineFault

_LOG = logging.getLogger(__name__)
HANDLER_LOG_PERIOD = 2.0   # [s] a handler that keeps raising is logged (with its traceback) at most this often


@dataclass(frozen=True)
class Fault:
    fault: LineFault
    detail: str


class LineAssembler:
    """Splits a byte stream into lines at b"\\n" (a trailing b"\\r" is removed).

    * The bytes before the first newline after (re)connecting are a fragment of a line whose start
      was missed: dropped as PARTIAL (a cut-off number would otherwise parse as a wrong value).
    * A line longer than ``max_line`` bytes is dropped as OVERSIZED, together with everything up to
      the next newline, so memory stays bounded whatever arrives.
    * A line with bytes outside printable ASCII (and tab) is dropped as GARBAGE.
    """

    def __init__(self, max_line: int = 256, synced: bool = False):
        if max_line < 8:
            raise ValueError(f"max_line must be >= 8 bytes, got {max_line}")
        self.max_line = max_line
        self._buf = bytearray()
        self._synced = synced
        self._discarding = False

    def resync(self) -> None:
        """Forget the buffer: the next bytes may start mid-line (call after reconnecting)."""
        self._buf.clear()
        self._synced = False
        self._discarding = False

    def assume_line_start(self) -> None:
        """The next byte starts a line (the device was silent when the port opened, e.g. it reset)."""
        if not self._buf and not self._discarding:
            self._synced = True

    def feed(self, data: bytes) -> tuple[list[str], list[Fault]]:
        lines: list[str] = []
        faults: list[Fault] = []
        start = 0
        while True:
            nl = data.find(b"\n", start)
            chunk = data[start:] if nl < 0 else data[start:nl]
            if not self._discarding:
                self._buf += chunk
                if len(self._buf) > self.max_line:
                    faults.append(Fault(LineFault.OVERSIZED, f"more than {self.max_line} bytes without a newline"))
                    self._buf.clear()
                    self._discarding = True
            if nl < 0:
                break
            start = nl + 1
            if self._discarding:               # the end of an oversized line: skip it, resume after
                self._discarding = False
                self._synced = True
                continue
            raw = bytes(self._buf)
            self._buf.clear()
            if not self._synced:
                self._synced = True
                if raw.strip(b"\r"):
                    faults.append(Fault(LineFault.PARTIAL, f"{len(raw)} bytes before the first newline"))
                continue
            if raw.endswith(b"\r"):
                raw = raw[:-1]
            if any(b < 0x20 and b != 0x09 or b > 0x7E for b in raw):
                faults.append(Fault(LineFault.GARBAGE, repr(raw[:40])))
                continue
            lines.append(raw.decode("ascii"))
        return lines, faults


class LinkState(enum.Enum):
    CONNECTING = "connecting"
    CONNECTED = "connected"
    DISCONNECTED = "disconnected"
    STOPPED = "stopped"


@dataclass(frozen=True)
class LinkConfig:
    port: str
    baud: int
    max_line: int = 256
    backoff_min: float = 0.1      # [s] first retry delay after a failure
    backoff_max: float = 2.0      # [s] retry delay ceiling (the delay doubles each failed attempt)
    read_timeout: float = 0.02    # [s] pyserial read timeout: bounds the reader's reaction time
    sync_gap: float = 0.05        # [s] first byte later than this after opening: it starts a line


class SerialLink:
    """One port, one reader thread. ``write_line`` may be called from any thread."""

    def __init__(self, config: LinkConfig, on_line: Callable[[str, float], None],
                 on_fault: Callable[[Fault], None] | None = None,
                 on_state: Callable[[LinkState, str], None] | None = None,
                 clock: Callable[[], float] = time.monotonic):
        self.config = config
        self._on_line = on_line
        self._on_fault = on_fault or (lambda f: None)
        self._on_state = on_state or (lambda s, why: None)
        self._clock = clock
        self._assembler = LineAssembler(config.max_line)
        self._serial: serial.Serial | None = None
        self._write_lock = threading.Lock()
        self._stop = threading.Event()
        self._thread: threading.Thread | None = None
        self.state = LinkState.DISCONNECTED
        self.connections = 0           # successful opens so far
        self.bytes_in = 0
        self.handler_errors = 0        # exceptions raised by on_line / on_fault (logged, survived)
        self._handler_logged_at = -float("inf")
        self._opened_at = 0.0
        self._awaiting_first_byte = False

    # -- life cycle ---------------------------------------------------------------------------
    def start(self) -> SerialLink:
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"serial:{self.config.port}", daemon=True)
        self._thread.start()
        return self

    def stop(self, timeout: float = 2.0) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout)
        self._close()
        self._set_state(LinkState.STOPPED, "stopped")

    @property
    def connected(self) -> bool:
        return self.state is LinkState.CONNECTED

    def write_line(self, text: str) -> bool:
        """Write text + "\\n". False (nothing written) when not connected or the write failed."""
        with self._write_lock:
            port = self._serial
            if port is None:
                return False
            try:
                port.write(text.encode("ascii") + b"\n")
                return True
            except (serial.SerialException, OSError) as exc:
                _LOG.warning("write to %s failed: %s", self.config.port, exc)
                return False

    # -- reader thread ------------------------------------------------------------------------
    def _set_state(self, state: LinkState, why: str):
        if state is not self.state:
            self.state = state
            try:
                self._on_state(state, why)
            except Exception:  # noqa: BLE001 - same reason as for line handlers
                _LOG.exception("state handler for %s raised", self.config.port)
                self.handler_errors += 1

    def _close(self):
        with self._write_lock:
            port, self._serial = self._serial, None
        if port is not None:
            try:
                port.close()
            except (serial.SerialException, OSError):
                pass

    def _open(self) -> bool:
        self._set_state(LinkState.CONNECTING, f"opening {self.config.port} at {self.config.baud} baud")
        try:
            port = serial.Serial(self.config.port, self.config.baud, timeout=self.config.read_timeout,
                                 write_timeout=0.5)
        except (serial.SerialException, OSError, ValueError) as exc:
            self._set_state(LinkState.DISCONNECTED, f"cannot open {self.config.port}: {exc}")
            return False
        # Bytes queued before we opened are stale; and if the device then stays silent for a moment
        # (an Arduino rebooting on the DTR pulse of the open) its first byte starts a line. If bytes
        # keep flowing (no reset), we joined mid-line and the first fragment is dropped as PARTIAL.
        try:
            port.reset_input_buffer()
        except (serial.SerialException, OSError):
            pass
        self._assembler.resync()
        self._opened_at = self._clock()
        self._awaiting_first_byte = True
        with self._write_lock:
            self._serial = port
        self.connections += 1
        self._set_state(LinkState.CONNECTED, f"{self.config.port} open at {self.config.baud} baud")
        return True

    def _run(self):
        delay = self.config.backoff_min
        while not self._stop.is_set():
            if self._serial is None:
                if not self._open():
                    self._stop.wait(delay)
                    delay = min(2.0 * delay, self.config.backoff_max)
                    continue
                delay = self.config.backoff_min
            try:
                port = self._serial
                data = port.read(max(1, port.in_waiting)) if port is not None else b""
            except (serial.SerialException, OSError, TypeError) as exc:
                # TypeError: pyserial can raise it when the fd is closed under it during a read
                self._close()
                self._set_state(LinkState.DISCONNECTED, f"{self.config.port} lost: {exc}")
                continue
            if not data:
                continue
            now = self._clock()
            if self._awaiting_first_byte:
                self._awaiting_first_byte = False
                if now - self._opened_at >= self.config.sync_gap:
                    self._assembler.assume_line_start()
            self.bytes_in += len(data)
            lines, faults = self._assembler.feed(data)
            try:
                for fault in faults:
                    self._on_fault(fault)
                for line in lines:
                    self._on_line(line, now)
            except Exception:  # noqa: BLE001 - a bug in a handler must not kill the port's only reader
                self.handler_errors += 1
                # throttled: a bug hit by every line would otherwise log a traceback 200 times a second
                if now - self._handler_logged_at >= HANDLER_LOG_PERIOD:
                    _LOG.exception("handler for %s raised (%d times so far); the line was dropped, reading "
                                   "continues", self.config.port, self.handler_errors)
                    self._handler_logged_at = now
