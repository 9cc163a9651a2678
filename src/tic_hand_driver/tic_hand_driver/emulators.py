"""Emulated hardware on pseudo-terminals: the driver tests, the fault campaign, bring-up without hardware.

``ArtichokeEmulator`` plays the Openbionics Artichoke firmware and ``FsrBoardEmulator`` our FSR
sketch, each in a thread on the master side of a pty; the driver opens a stable symlink to the slave
side (like a udev /dev/serial/by-id name), so a test can make the device vanish and come back under
the same path. Both speak the protocols as the real devices do, banner and replies included, and
the Artichoke emulator reproduces the firmware's habits the driver has to cope with: it treats all
bytes that arrive together as one command, its A0/A10 commands are toggles whose state persists
across reboots (EEPROM), it only reads serial at the end of a demo cycle, and every new connection
reboots it (DTR reset).

Users import it as ``tic_hand_driver.emulators``: the driver's tests, tests/test_driver_swap.py,
scripts/emulate_hardware.py, scripts/fault_campaign.py and the driver benchmarks in bench/.
"""

from __future__ import annotations

import os
import pty
import re
import select
import termios
import threading
import time
import tty
from pathlib import Path

import numpy as np

from tic_hand_driver import fsr_board
from tic_hand_driver.fsr_calibration import FsrCalibration


class _PtyDevice:
    """A device on a pty master, reachable through ``self.path`` (a symlink to the slave)."""

    SENTINEL_SPEED = termios.B50             # set on our pty; an open by pyserial changes it

    def __init__(self, path: Path, reset_on_open: bool = True, boot_delay: float = 0.1):
        self.path = Path(path)
        self.reset_on_open = reset_on_open       # an Arduino reboots on the DTR pulse when the port opens
        self.boot_delay = boot_delay             # [s] bootloader time before the sketch prints
        self._boot_at = None
        self._lock = threading.RLock()
        self._stop = threading.Event()
        self._master = None
        self._slave = None
        self._thread = None
        self.boots = 0
        self.running = False                     # the sketch is running (not powered off or in the bootloader)
        self.opens = 0
        self.received: list[bytes] = []          # every command chunk as the firmware saw it
        self.received_at: list[float] = []       # when each chunk was processed (monotonic)

    # -- pty plumbing --------------------------------------------------------------------------
    def _open_pty(self):
        master, slave = pty.openpty()
        tty.setraw(slave)                        # no echo / newline translation before pyserial opens it
        self._set_sentinel(slave)
        os.set_blocking(master, False)
        self._master, self._slave = master, slave
        tmp = self.path.with_suffix(".tmp")
        if tmp.is_symlink():
            tmp.unlink()
        tmp.symlink_to(os.ttyname(slave))
        tmp.replace(self.path)

    def _set_sentinel(self, fd):
        attrs = termios.tcgetattr(fd)
        attrs[4] = attrs[5] = self.SENTINEL_SPEED
        termios.tcsetattr(fd, termios.TCSANOW, attrs)

    def _poll_open(self):
        """Detect the driver opening the port (it sets the baud rate) and reboot like an Arduino."""
        if self._master is None:
            return
        if self._boot_at is None and termios.tcgetattr(self._master)[4] != self.SENTINEL_SPEED:
            self._set_sentinel(self._slave)
            self.opens += 1
            if self.reset_on_open:
                self.running = False             # DTR pulse: the bootloader runs, the sketch is silent
                self._boot_at = time.monotonic() + self.boot_delay
        if self._boot_at is not None and time.monotonic() >= self._boot_at:
            self._boot_at = None
            self._boot()

    def _close_pty(self):
        for fd in (self._master, self._slave):
            if fd is not None:
                try:
                    os.close(fd)
                except OSError:
                    pass
        self._master = self._slave = None
        if self.path.is_symlink():
            self.path.unlink()

    def write(self, data: bytes):
        with self._lock:
            if self._master is None:
                return
            try:
                os.write(self._master, data)
            except (BlockingIOError, OSError):
                pass                               # nobody reading: a real USB CDC drops it too

    def println(self, text: str = ""):
        self.write(text.encode("ascii") + b"\r\n")   # Arduino println ends lines with \r\n

    def _read_available(self, wait: float) -> bytes:
        master = self._master
        if master is None:
            time.sleep(wait)
            return b""
        try:
            ready, _, _ = select.select([master], [], [], wait)
            if ready:
                return os.read(master, 4096)
        except (BlockingIOError, OSError, ValueError):
            time.sleep(wait)
        return b""

    # -- life cycle ------------------------------------------------------------------------------
    def start(self):
        self._open_pty()
        self._boot()                             # powered up; if it resets on open it boots again then
        self._thread = threading.Thread(target=self._run, daemon=True, name=type(self).__name__)
        self._thread.start()
        return self

    def stop(self):
        self._stop.set()
        if self._thread is not None:
            self._thread.join(2.0)
        with self._lock:
            self._close_pty()

    def unplug(self):
        """The device disappears: the pty closes (the driver's reads fail) and the path goes away."""
        with self._lock:
            self.running = False                 # USB-powered: unplugged means powered off
            self._close_pty()

    def replug(self):
        """The device comes back under the same path: it powers up (boots), and boots again when the
        driver opens the port if it resets on open."""
        with self._lock:
            self._open_pty()
            self._boot()

    def reboot(self):
        """A firmware reset while connected (brown-out, watchdog): the banner comes again."""
        with self._lock:
            self._boot()

    def __enter__(self):
        return self.start()

    def __exit__(self, *exc):
        self.stop()

    def _boot(self):
        raise NotImplementedError

    def _run(self):
        raise NotImplementedError


class ArtichokeEmulator(_PtyDevice):
    """The Artichoke V1.1 firmware on an ATmega2560 with five FingerLib fingers."""

    MIN_POS, MAX_POS = 50, 973               # FingerLib travel limits [counts]

    def __init__(self, path, demo_on=True, research_on=False, stream_hz=100.0, demo_cycle_s=0.4,
                 full_speed_counts_per_s=2000.0, initial_raw=(300, 400, 500, 600, 700), banner=True,
                 reset_on_open=True, demo_moves=True):
        super().__init__(path, reset_on_open)
        self.demo_moves = demo_moves             # False: keep the fingers still in demo mode (exact checks)
        self.samples_sent = 0
        self.demo_on = demo_on                   # persisted flags (EEPROM)
        self.research_on = research_on
        self.stream_hz = stream_hz
        self.demo_cycle_s = demo_cycle_s
        self.full_speed = full_speed_counts_per_s
        self.banner = banner
        self.pos = np.array(initial_raw, dtype=float)
        self.target = self.pos.copy()
        self.speed = np.full(5, 200.0)
        self.streaming_paused = False
        self.estops = 0
        self._pending: list[bytes] = []

    def _boot(self):
        self.boots += 1
        self.running = True
        self.target = self.pos.copy()            # after a reset FingerLib holds the current position
        if not self.banner:
            return
        self.println("Open Bionics - Artichoke V1.10")
        self.println("Almond board")
        self.println("Right Hand")
        if self.demo_on:
            self.println("Start up demo mode ON")
            self.println("Enter A0 to disable this mode")
            self.println("The hand is only responsive to serial commands ")
            self.println("at the end of each demo cycle")

    # the firmware's parser: strchr for the letter, strtod after it (parsenumber in SerialControl.cpp)
    @staticmethod
    def _code(buf: str, letter: str):
        i = buf.find(letter)
        if i < 0:
            return None
        m = re.match(r"\s*[-+]?\d+(\.\d*)?", buf[i + 1:])
        return float(m.group(0)) if m else 0.0

    def _process(self, chunk: bytes):
        self.received.append(chunk)
        self.received_at.append(time.monotonic())
        buf = chunk.decode("ascii", "replace")
        self.write(b"\n")
        self.println(buf)                        # the echo (cmdBuff still holds the sender's newline)
        finger, pos, speed = self._code(buf, "F"), self._code(buf, "P"), self._code(buf, "S")
        advanced, helpflag = self._code(buf, "A"), self._code(buf, "?")
        if finger is not None:
            n = int(min(max(finger, 0), 4))
            self.write(b"\n")
            self.println(f"Finger {n}")
            self.println("Direction Close")
            self.println(f"Stop Position {int(min(max(pos, 0), 100))}" if pos is not None else "Stop Position None")
            if speed is not None:
                self.speed[n] = min(max(speed, 0), 255)
            self.println(f"Speed {int(self.speed[n])}")
            if pos is not None:
                p = int(min(max(pos, 0), 100))
                self.target[n] = min(max(p * 1023 // 100, self.MIN_POS), self.MAX_POS)   # map() then constrain
        elif helpflag is not None:
            for line in ("", "         Open Bionics Serial Commands - Artichoke ",
                         "A0          Toggle 'Demo Mode' ON/OFF", "A5          Emergency stop motors",
                         "A10         Research Mode 0, fast position control", "Examples",
                         "F0 O S200   Thumb Open at speed 200", ""):
                self.println(line)
            if self.demo_on:
                self.println("Demo mode, enter 'A0' to disable this mode")
            if self.research_on:
                self.println("Research mode 0, enter 'A10' to disable this mode")
        elif advanced is not None:
            a = int(min(max(advanced, 0), 15))
            if a == 0:
                self.demo_on = not self.demo_on
                self.println(f"Demo mode toggled {'ON' if self.demo_on else 'OFF'}")
            elif a == 5:
                self.target = self.pos.copy()
                self.estops += 1
                self.println("Stop Motors")
            elif a == 10:
                self.research_on = not self.research_on
                self.println(f"Research mode 1 toggled {'ON' if self.research_on else 'OFF'}")

    def _run(self):
        last = time.monotonic()
        next_stream = last
        next_demo_end = last + self.demo_cycle_s
        while not self._stop.is_set():
            data = self._read_available(0.001)
            if data:
                # getCmd(): keep reading while bytes keep coming (1 ms apart): it is all one command
                while True:
                    more = self._read_available(0.002)
                    if not more:
                        break
                    data += more
                with self._lock:
                    self._pending.append(data)
            now = time.monotonic()
            with self._lock:
                self._poll_open()
                if self.demo_on:
                    # demo mode: the fingers cycle and serial is read only at the end of each cycle
                    if self.demo_moves:
                        phase = (now % (2 * self.demo_cycle_s)) < self.demo_cycle_s
                        self.target[:] = self.MAX_POS if phase else self.MIN_POS
                    if now >= next_demo_end:
                        next_demo_end = now + self.demo_cycle_s
                        pending, self._pending = self._pending, []
                        for chunk in pending:
                            self._process(chunk)
                else:
                    pending, self._pending = self._pending, []
                    for chunk in pending:
                        self._process(chunk)
                dt = now - last
                step = self.speed / 255.0 * self.full_speed * dt
                self.pos += np.clip(self.target - self.pos, -step, step)
                if self.research_on and not self.streaming_paused and self.running and now >= next_stream:
                    next_stream = now + 1.0 / self.stream_hz
                    self.println(",".join(str(int(round(v))) for v in self.pos))
                    self.samples_sent += 1
            last = now

    # -- for assertions ----------------------------------------------------------------------------
    def finger_commands(self) -> list[str]:
        return [c.decode().strip() for c in self.received if c.startswith(b"F")]


class FsrBoardEmulator(_PtyDevice):
    """fsr_board.ino: banner, then t_ms,a0,a1,a2*CS at rate_hz; forces set by the test."""

    def __init__(self, path, rate_hz=200.0, calibration: FsrCalibration | None = None, noise_counts=0.0,
                 seed=0, reset_on_open=True):
        super().__init__(path, reset_on_open)
        self.rate_hz = rate_hz
        self.calibration = calibration or FsrCalibration.default()
        self.noise_counts = noise_counts
        self.rng = np.random.default_rng(seed)
        self.force = np.zeros(3)                 # [N] true fingertip forces, set by the test
        self.clock_rate = 1.0                    # board millis() per host millisecond (set_clock_rate)
        self.paused = False
        self.sent = 0
        self.sent_log: list[tuple[int, float]] = []   # (board millis, host monotonic) of each data line sent
        self._boot_time = time.monotonic()
        self._clock_base_ms, self._clock_since = 0.0, self._boot_time

    def counts(self) -> np.ndarray:
        ideal = self.calibration.newtons_to_counts(self.force)
        noisy = ideal + self.noise_counts * self.rng.standard_normal(3)
        return np.clip(np.rint(noisy), 0, 1023).astype(int)

    def set_clock_rate(self, rate: float):
        """From now on millis() runs `rate` times the host clock (a slow or fast resonator), continuously."""
        with self._lock:
            now = time.monotonic()
            self._clock_base_ms, self._clock_since = self._board_ms(now), now
            self.clock_rate = rate

    def step_clock(self, delta_ms: float):
        """millis() jumps by delta_ms (negative: back) from now on and keeps its rate (a glitch of the
        board's clock, not a reboot: no banner)."""
        with self._lock:
            self._clock_base_ms += delta_ms

    def send_times(self, stamped) -> np.ndarray:
        """For each (board_ms, stamp) a driver stamped, in order, the rows (send time, stamp) with the
        time this emulator sent that line (host monotonic); board times repeat after a step back, so
        the two sequences are walked together. Lines no longer in sent_log are left out."""
        sent_log = list(self.sent_log)
        out, j = [], 0
        for board_ms, stamp in stamped:
            while j < len(sent_log) and sent_log[j][0] != board_ms:
                j += 1
            if j == len(sent_log):
                break
            out.append((sent_log[j][1], stamp))
            j += 1
        return np.array(out).reshape(-1, 2)

    def _board_ms(self, now: float) -> float:
        return self._clock_base_ms + (now - self._clock_since) * 1000.0 * self.clock_rate

    def _boot(self):
        self.boots += 1
        self.running = True
        self._boot_time = time.monotonic()
        self._clock_base_ms, self._clock_since = 0.0, self._boot_time
        self.println(f"# tic_fsr_board v{fsr_board.PROTOCOL_VERSION} channels=3 "
                     f"rate_hz={int(self.rate_hz)} adc_bits=10")

    def _run(self):
        next_t = time.monotonic()
        while not self._stop.is_set():
            # the sketch ignores input; sleep in select until the next sample is due
            self._read_available(min(0.005, max(0.0, next_t - time.monotonic())))
            now = time.monotonic()
            if now < next_t:
                continue
            next_t += 1.0 / self.rate_hz
            if next_t < now:                     # fell behind (loaded machine): do not burst
                next_t = now + 1.0 / self.rate_hz
            with self._lock:
                self._poll_open()
                if not self.paused and self.running:
                    board_ms = int(self._board_ms(now))
                    self.println(fsr_board.format_sample(board_ms, self.counts()))
                    self.sent += 1
                    # as the line carries it: millis() is unsigned and wraps (a step back from under its
                    # size wraps too)
                    self.sent_log.append((board_ms % fsr_board.BOARD_CLOCK_WRAP_MS, now))
                    del self.sent_log[:-4000]            # the last 20 s at 200 Hz
