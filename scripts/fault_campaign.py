#!/usr/bin/env python3
"""Fault campaign: hand_driver and the reactive law against faults and bad input, on emulated hardware.

    source scripts/env.sh
    python scripts/fault_campaign.py                  # every case, a table at the end (about 2-3 min)
    python scripts/fault_campaign.py --cases fsr_unplug,bad_commands --markdown

The driver runs in this process (a private rclpy context on its own ROS domain) against the emulated
Artichoke firmware and FSR board of tic_hand_driver.emulators on pseudo-terminals; a
probe node subscribes like any downstream node. Each case injects one kind of fault `count` times
and checks, against what the emulators sent and received:

* nothing malformed is published as a force (tactile count <= valid lines the board sent);
* every chunk the firmware received is one well-formed line with every value in its range (a
  merged chunk would be two lines the firmware reads as one);
* no handler traceback (the serial readers' handler_errors stay 0);
* after the fault, hand/state is OK again within 1 s of valid data (where the case ends in OK).

The reactive cases run tic_reactive's ReactiveController directly. The file cases (issue 23) run in this
process, without the rig: every loader a node or the experiment uses (object file, slip and FSR
calibration, marker layout, --params-file) against 19 bad versions of its file (wrong type, a boolean or
a list for a number, a 400-digit integer, .inf, .nan, a missing required field, mixed key types, an
unknown key, binary, NUL bytes, empty, not YAML, a list, nesting beyond the parser, a YAML alias bomb, a folder,
/dev/zero, no file),
bad trial JSONs, every output command on an unusable path and on a full disk, MCAP files cut by 1-200
bytes and a folder given as a bag. They count tracebacks (any exception but the project's error type:
must be 0), check that every message names the file and the field, and that no partial file is left.
Exit code 1 if any case fails.
tests/test_fault_campaign.py runs a fast subset of the same cases.
"""

from __future__ import annotations

import argparse
import math
import os
import random
import re
import sys
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
OK_WITHIN = 1.0          # [s] of valid data after a serial fault, back to STATUS_OK
FRESH = 0.05             # [s] the reactive node's default tactile_timeout
# a clock fault makes (nearly) every later sample stale; on a loaded machine the serial reader itself
# is sometimes more than 50 ms late (seen: 0.6-1.4 % of samples at load 17 on 2 cores), so the
# verdict allows a few
STALE_ALLOWED = 0.05
# the driver's parameters here: the shipped defaults, with the hand-shake waits shortened so that a
# case does not wait out the 15 s demo-mode reply timeout
DRIVER_PARAMS = {"banner_timeout": 1.0, "reply_timeout": 3.0, "reconnect_backoff_min": 0.05,
                 "reconnect_backoff_max": 0.2}
_FIRMWARE_LINE = re.compile(r"^(F(?P<f>\d+) P(?P<p>\d+) S(?P<s>\d+)|A0|A5|A10|\?)\n$")


@dataclass
class Outcome:
    case: str
    count: int
    behaviour: str
    ok: bool


def wait_for(predicate, timeout, period=0.01):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(period)
    return bool(predicate())


class Rig:
    """Emulated firmware and FSR board on ptys, hand_driver and a probe on a private context."""

    def __init__(self, workdir: Path, domain: int, **params):
        import rclpy
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.parameter import Parameter
        from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

        from tic_hand_driver import emulators as em
        from tic_hand_driver.driver_node import HandDriverNode
        from tic_msgs.msg import HandCommand, HandState, Tactile
        from tic_msgs.srv import ResetGrasp

        self.HandCommand, self.ResetGrasp = HandCommand, ResetGrasp
        workdir.mkdir(parents=True, exist_ok=True)
        self.firmware = em.ArtichokeEmulator(workdir / "ttyHAND", demo_on=False, research_on=True,
                                             demo_moves=False).start()
        self.board = em.FsrBoardEmulator(workdir / "ttyFSR").start()
        self.board.force[:] = [1.0, 1.5, 0.8]
        self.context = rclpy.Context()
        rclpy.init(context=self.context, domain_id=domain)
        self.executor = SingleThreadedExecutor(context=self.context)
        overrides = {"hand_port": str(workdir / "ttyHAND"), "fsr_port": str(workdir / "ttyFSR"),
                     **DRIVER_PARAMS, **params}
        self.driver = HandDriverNode(context=self.context,
                                     parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])
        # every line the driver writes, with the time its write returned: the spacing is judged here,
        # at the driver (the emulator shares this process's GIL and can read two lines late as one)
        self.writes: list[tuple[float, str]] = []
        link_write = self.driver.hand_link.write_line

        def logged_write(text):
            ok = link_write(text)
            self.writes.append((time.monotonic(), text))
            return ok

        self.driver.hand_link.write_line = logged_write
        # (arrival at the driver, age of the stamp then) per tactile sample: the board clock's
        # quality, without the delivery delays of this loaded process
        self.stamp_ages: list[tuple[float, float]] = []
        on_fsr_line = self.driver.core.on_fsr_line

        def logged_fsr_line(line, now):
            sample, dropped = on_fsr_line(line, now)
            if sample is not None:
                self.stamp_ages.append((now, now - sample.stamp))
            return sample, dropped

        self.driver.core.on_fsr_line = logged_fsr_line
        self.probe = Node("fault_probe", context=self.context)
        qos = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=100,
                         durability=DurabilityPolicy.VOLATILE)
        self.lock = threading.Lock()
        self.states: list[tuple[float, int, str]] = []
        self.tactile: list[tuple[float, float]] = []          # (monotonic arrival, age = arrival - stamp)
        self.probe.create_subscription(HandState, "hand/state", self._on_state, qos)
        self.probe.create_subscription(Tactile, "tactile", self._on_tactile, qos)
        self.command_pub = self.probe.create_publisher(HandCommand, "hand/command", qos)
        self.reset_client = self.probe.create_client(ResetGrasp, "hand/reset_grasp")
        for node in (self.driver, self.probe):
            self.executor.add_node(node)
        self.thread = threading.Thread(target=self.executor.spin, daemon=True)
        self.thread.start()

    def _on_state(self, msg):
        with self.lock:
            self.states.append((time.monotonic(), int(msg.status), msg.message))

    def _on_tactile(self, msg):
        stamp = msg.header.stamp.sec + msg.header.stamp.nanosec * 1e-9
        age = self.probe.get_clock().now().nanoseconds * 1e-9 - stamp    # both on the ROS (system) clock
        with self.lock:
            self.tactile.append((time.monotonic(), age))

    # -- observations -----------------------------------------------------------------------------
    def status(self):
        with self.lock:
            return self.states[-1][1] if self.states else None

    def ok_since(self, t0):
        """First time >= t0 at which hand/state said OK, or None."""
        with self.lock:
            return next((t for t, s, _ in self.states if t >= t0 and s == 0), None)

    def statuses_since(self, t0):
        with self.lock:
            return {s for t, s, _ in self.states if t >= t0}

    def tactile_since(self, t0):
        """(arrival, age) of the tactile messages that arrived since t0 (monotonic)."""
        with self.lock:
            return [(t, age) for t, age in self.tactile if t >= t0]

    def wait_ok(self, timeout=15.0):
        return wait_for(lambda: self.status() == 0, timeout)

    def reset(self, confirmed):
        if not self.reset_client.wait_for_service(timeout_sec=3.0):
            return None
        request = self.ResetGrasp.Request()
        request.operator_confirmed = confirmed
        future = self.reset_client.call_async(request)
        wait_for(future.done, 5.0)
        return future.result() if future.done() else None

    def command(self, stroke):
        msg = self.HandCommand()
        msg.stroke = [float(x) for x in stroke]
        self.command_pub.publish(msg)

    def firmware_violations(self):
        """Lines the firmware got that are not well formed with every value in range, and finger
        lines or stops the driver wrote closer together than its 20 ms command period."""
        bad = []
        for chunk in list(self.firmware.received):
            for line in chunk.decode("ascii", "replace").splitlines(keepends=True):
                m = _FIRMWARE_LINE.match(line)
                if not m or (m["f"] is not None and not (int(m["f"]) <= 4 and int(m["p"]) <= 100
                                                         and int(m["s"]) <= 255)):
                    bad.append(line)
        period = self.driver.params.command_period
        spaced = [(t, text) for t, text in list(self.writes) if text.startswith(("F", "A5"))]
        bad += [f"{b} {(tb - ta) * 1e3:.1f} ms after {a}" for (ta, a), (tb, b) in zip(spaced, spaced[1:], strict=False)
                if tb - ta < period]
        return bad

    def merged_chunks(self):
        """Chunks in which the emulator read more than one line (see self.writes)."""
        return sum(chunk.count(b"\n") > 1 for chunk in list(self.firmware.received))

    def handler_errors(self):
        return self.driver.hand_link.handler_errors + self.driver.fsr_link.handler_errors

    def close(self):
        import rclpy

        self.driver.close()
        self.executor.shutdown(timeout_sec=2.0)
        self.thread.join(timeout=5.0)
        self.driver.destroy_node()
        self.probe.destroy_node()
        rclpy.shutdown(context=self.context)
        self.firmware.stop()
        self.board.stop()


def _serial_checks(rig, extra_ok=True):
    """(ok, text) for the checks every serial case shares."""
    bad = rig.firmware_violations()
    errors = rig.handler_errors()
    text = []
    if bad:
        text.append(f"{len(bad)} malformed or closely spaced lines e.g. {bad[0]!r}")
    if errors:
        text.append(f"{errors} handler tracebacks")
    return extra_ok and not bad and not errors, "; ".join(text)


# -- serial cases ---------------------------------------------------------------------------------
def _inject_then_recover(rig, device, lines, name):
    """Write `lines` into a device's stream among its valid lines, then time the recovery."""
    t0 = time.monotonic()
    sent_before = rig.board.sent
    n_tactile_before = len(rig.tactile_since(0))
    for line in lines:
        device.write(line + b"\r\n")
        time.sleep(0.004)
    t_end = time.monotonic()
    wait_for(lambda: rig.ok_since(t_end) is not None, 5.0)
    back = rig.ok_since(t_end)
    published = len(rig.tactile_since(0)) - n_tactile_before
    valid_sent = rig.board.sent - sent_before + 5            # lines in flight when counting began
    recovered = back is not None and back - t_end <= OK_WITHIN
    ok, problems = _serial_checks(rig, recovered and (device is not rig.board or published <= valid_sent))
    behaviour = (f"{published} tactile for {valid_sent - 5} valid board lines; OK again "
                 f"{f'{back - t_end:.2f} s' if back else 'never'} after; statuses {sorted(rig.statuses_since(t0))}")
    return ok, behaviour + (f"; {problems}" if problems else "")


def case_fsr_garbage(rig, count):
    rng = random.Random(1)
    lines = [bytes(rng.randrange(128, 256) for _ in range(rng.randrange(1, 30))) for _ in range(count)]
    return _inject_then_recover(rig, rig.board, lines, "garbage")


def case_fsr_bad_checksum(rig, count):
    from tic_hand_driver import fsr_board

    lines = []
    for k in range(count):
        line = fsr_board.format_sample(10_000 + k, [500, 600, 700])
        payload, cs = line.split("*")
        lines.append(f"{payload.replace('5', '4', 1)}*{cs}".encode())   # one digit changed, old checksum
    return _inject_then_recover(rig, rig.board, lines, "checksum")


def case_fsr_fuzz(rig, count):
    rng = random.Random(2)
    alphabet = "0123456789,*#ABCDEF -."
    lines = [("".join(rng.choice(alphabet) for _ in range(rng.randrange(0, 40)))).encode() for _ in range(count)]
    return _inject_then_recover(rig, rig.board, lines, "fuzz")


def case_fsr_oversized(rig, count):
    return _inject_then_recover(rig, rig.board, [b"1" * 1000 for _ in range(count)], "oversized")


def case_hand_long_field(rig, count):
    return _inject_then_recover(rig, rig.firmware, [b"300," + b"9" * 20 + b",500,600,700"] * count, "long")


def case_hand_garbage(rig, count):
    rng = random.Random(3)
    alphabet = "0123456789,. -+x"
    lines = [("".join(rng.choice(alphabet) for _ in range(rng.randrange(1, 40)))).encode() for _ in range(count)]
    return _inject_then_recover(rig, rig.firmware, lines, "garbage")


def _unplug(rig, device, count):
    worst, ok_all = 0.0, True
    for _ in range(count):
        device.unplug()
        wait_for(lambda: rig.status() == 2 or rig.status() == 1, 3.0)
        lost = rig.status()
        time.sleep(0.3)
        device.replug()
        t_back = time.monotonic()
        # valid data again: the first position line / FSR line after the replug
        wait_for(lambda t=t_back: rig.ok_since(t) is not None, 10.0)
        back = rig.ok_since(t_back)
        took = (back - t_back) if back else math.inf
        worst = max(worst, took)
        ok_all &= lost in (1, 2) and back is not None
    # from the replug: includes the DTR reboot (0.1 s) and, for the hand, the hand-shake's quiet time
    # after the banner (0.3 s); the 1 s rule counts from valid data, which comes after both
    ok, problems = _serial_checks(rig, ok_all and worst <= OK_WITHIN + 0.5)
    return ok, (f"status {lost} while unplugged; OK again at most {worst:.2f} s after the replug "
                f"(DTR reboot and hand-shake included)" + (f"; {problems}" if problems else ""))


def case_hand_unplug(rig, count):
    return _unplug(rig, rig.firmware, count)


def case_fsr_unplug(rig, count):
    return _unplug(rig, rig.board, count)


def case_firmware_reboot(rig, count):
    worst = 0.0
    for _ in range(count):
        t0 = time.monotonic()
        rig.firmware.reboot()
        wait_for(lambda t=t0: rig.statuses_since(t) - {0}, 3.0)     # the driver saw the banner
        with rig.lock:
            t_bad = next((t for t, st, _ in rig.states if t >= t0 and st != 0), t0)
        wait_for(lambda t=t_bad: rig.ok_since(t) is not None, 10.0)
        back = rig.ok_since(t_bad)
        worst = max(worst, (back - t0) if back else math.inf)
    ok, problems = _serial_checks(rig, worst <= OK_WITHIN + 0.5)
    return ok, f"OK again at most {worst:.2f} s after the banner (a new hand-shake)" + \
        (f"; {problems}" if problems else "")


def case_fsr_future_line(rig, count):
    from tic_hand_driver import fsr_board

    ages = []
    time.sleep(1.0)                                    # a stream that has been running for a while
    for _ in range(count):
        board_ms = int(rig.board._board_ms(time.monotonic())) + 600     # 0.6 s ahead
        rig.board.println(fsr_board.format_sample(board_ms, rig.board.counts()))
        t0 = time.monotonic()
        time.sleep(0.5)
        ages += [age for t, age in list(rig.stamp_ages) if t >= t0 + 0.01]
    ages = np.array(ages)
    stale = int(np.sum(ages > FRESH))
    statuses = rig.statuses_since(0)
    ok, problems = _serial_checks(rig, len(ages) > 0 and stale <= len(ages) * STALE_ALLOWED and 0 in statuses)
    return ok, (f"after each: {stale}/{len(ages)} samples stamped more than {FRESH} s before they arrived "
                f"(median age {np.median(ages) * 1e3:.1f} ms); outliers rejected "
                f"{rig.driver.core.clock.outliers}") + (f"; {problems}" if problems else "")


def case_fsr_clock_slow(rig, count):
    rig.board.set_clock_rate(0.97)                     # 3 % slow: far beyond a resonator's 0.5 %
    t0 = time.monotonic()
    seen = wait_for(lambda: 4 in rig.statuses_since(t0), 12.0)
    ages = np.array([age for t, age in list(rig.stamp_ages) if t >= t0 + 2.0])
    forwarded_before = len(rig.firmware.finger_commands())
    rig.command([0.4, 0.4, 0.4])
    moved = wait_for(lambda: len(rig.firmware.finger_commands()) > forwarded_before, 2.0)
    rig.board.set_clock_rate(1.0)
    stale = int(np.sum(ages > FRESH)) if ages.size else -1
    ok, problems = _serial_checks(rig, seen and moved and ages.size > 0 and stale <= ages.size * STALE_ALLOWED)
    return ok, (f"STATUS_CLOCK_FAULT {'shown' if seen else 'NOT shown'} within {time.monotonic() - t0:.1f} s; "
                f"{stale}/{ages.size} samples stamped more than {FRESH} s before they arrived; commands "
                f"{'still forwarded' if moved else 'HELD'}") + \
        (f"; {problems}" if problems else "")


# issue 23: a board clock that steps back is flagged within this long, on hand/state too, and no sample
# after it is stamped more than EARLY_ALLOWED before the board sent it (the reactive node's 50 ms)
STEP_BACK_FLAG_WITHIN = 0.2
EARLY_ALLOWED = 0.050
# from under the 45 ms jitter allowance to beyond the 1 s taken for a reboot (no banner: flagged too)
STEP_BACK_SIZES_MS = (60, 300, 900, 5000)


def case_fsr_clock_step_back(rig, count):
    """millis() steps back (no banner, not a reboot) by each of STEP_BACK_SIZES_MS[:count]."""
    clock = rig.driver.core.clock
    original = clock.stamp
    rows, ok_all = [], True
    for step_ms in STEP_BACK_SIZES_MS[:count]:
        time.sleep(1.5)                                 # a settled estimate, the last fault's hold over
        # up for longer than the step (from under it, millis() would wrap: a jump forward)
        wait_for(lambda s=step_ms: rig.board._board_ms(time.monotonic()) > s + 1000.0, 10.0)
        stamped, flagged = [], []

        def recording(board_ms, host_time, stamped=stamped, flagged=flagged):
            stamp = original(board_ms, host_time)
            stamped.append((board_ms, stamp))
            if not flagged and "stepped back" in clock.health(host_time):
                flagged.append(host_time)
            return stamp

        clock.stamp = recording
        t_step = time.monotonic()
        rig.board.step_clock(-step_ms)
        shown = wait_for(lambda t=t_step: 4 in rig.statuses_since(t), 3.0)
        time.sleep(1.5)                                 # the samples after the step
        clock.stamp = original
        with rig.lock:
            on_state = next((t for t, st, _ in rig.states if t >= t_step and st == 4), None)
        pairs = rig.board.send_times(stamped)
        after = pairs[pairs[:, 0] >= t_step] if pairs.size else pairs
        early = float((after[:, 0] - after[:, 1]).max()) if after.size else math.inf
        detect = (flagged[0] - t_step) if flagged else math.inf
        state_delay = (on_state - t_step) if on_state is not None else math.inf
        back_ok = rig.wait_ok(5.0)
        ok = (shown and detect <= STEP_BACK_FLAG_WITHIN and state_delay <= STEP_BACK_FLAG_WITHIN
              and early <= EARLY_ALLOWED and len(after) > 100 and back_ok)
        ok_all &= ok
        rows.append(f"{step_ms} ms: flagged {detect * 1e3:.0f} ms, CLOCK_FAULT on hand/state "
                    f"{state_delay * 1e3:.0f} ms after the step, {len(after)} samples, the earliest "
                    f"{early * 1e3:.1f} ms before it was sent"
                    f"{'' if back_ok else ', NOT OK again'}")
    ok, problems = _serial_checks(rig, ok_all)
    return ok, "; ".join(rows) + (f"; {problems}" if problems else "")


def case_bad_commands(rig, count):
    before = len(rig.firmware.finger_commands())
    rng = np.random.default_rng(4)
    bad = [[math.nan, 0.5, 0.5], [0.5, math.inf, 0.5], [-0.1, 0.5, 0.5], [0.5, 1.5, 0.5], [1e300, 0, 0],
           [0.5, 0.5], [0.5, 0.5, 0.5, 0.5]]
    for k in range(count):
        rig.command(bad[k % len(bad)] if k % 2 else list(rng.uniform(0, 1, 3)))
        time.sleep(0.003)
    time.sleep(0.5)
    after = len(rig.firmware.finger_commands())
    ok, problems = _serial_checks(rig, rig.status() == 0)
    return ok, (f"{count // 2} bad commands rejected, {after - before} finger lines written for "
                f"{count - count // 2} valid ones, none out of range") + (f"; {problems}" if problems else "")


def case_command_burst(rig, count):
    t0 = time.monotonic()
    for k in range(count):
        rig.command([0.2 + 0.6 * ((k * 7) % 10) / 10.0] * 3)   # every command moves every finger
        time.sleep(0.002)
    time.sleep(1.0)
    times = [t for t, text in rig.writes if t >= t0 and text.startswith("F")]
    gaps = np.diff(times) if len(times) > 1 else np.array([1.0])
    # judged on the driver's write times; the emulator's reads, in this process, can lag behind
    ok, problems = _serial_checks(rig, len(times) > 10 and gaps.min() >= rig.driver.params.command_period)
    return ok, (f"{len(times)} finger lines written, smallest gap between writes {gaps.min() * 1e3:.1f} ms; "
                f"the emulator read {rig.merged_chunks()} chunks holding two lines (its thread was late)") + \
        (f"; {problems}" if problems else "")


def case_silent_hand(rig, count):
    rig.firmware.streaming_paused = True
    faulted = wait_for(lambda: rig.status() == 3, 5.0)
    estops = rig.firmware.estops
    rig.firmware.streaming_paused = False
    time.sleep(0.5)
    latched = rig.status() == 3
    refused = rig.reset(False)
    confirmed = rig.reset(True)
    back = wait_for(lambda: rig.status() == 0, 3.0)
    ok, problems = _serial_checks(rig, faulted and estops == 1 and latched and refused is not None
                                  and not refused.success and confirmed is not None and confirmed.success and back)
    return ok, (f"FAULT {'latched' if latched else 'NOT latched'}, {estops} A5, unconfirmed reset "
                f"{'refused' if refused is not None and not refused.success else 'accepted'}, confirmed reset "
                f"{'clears it' if back else 'does NOT clear it'}") + (f"; {problems}" if problems else "")


def case_handshake_failed(rig, count):
    # the firmware stops answering (powered down with USB still up) and the link is reopened: no banner,
    # no reply to '?': the hand-shake fails (FAULT); then the firmware comes back
    rig.firmware._process = lambda chunk: None          # reads and ignores every command
    rig.firmware.research_on = False
    rig.firmware.banner = False
    rig.firmware.unplug()
    rig.firmware.replug()
    failed = wait_for(lambda: rig.driver.core.session.state.name == "FAILED", 10.0)
    del rig.firmware._process                            # it answers again, and boots with research on
    rig.firmware.banner = True
    rig.firmware.research_on = True
    rig.firmware.reboot()
    streaming = wait_for(lambda: rig.driver.core.session.streaming, 10.0)
    response = rig.reset(True)
    back = wait_for(lambda: rig.status() == 0, 3.0)
    ok, problems = _serial_checks(rig, failed and streaming and response is not None and response.success and back)
    return ok, (f"hand-shake {'FAILED (FAULT)' if failed else 'did not fail'}, "
                f"{'recovered' if streaming else 'did NOT recover'} when the firmware answered, confirmed reset "
                f"{'-> OK' if back else 'refused'}") + (f"; {problems}" if problems else "")


# -- reactive cases (pure) ------------------------------------------------------------------------
def _controller():
    from tic_reactive.slip_law import ControllerConfig, ReactiveController, SlipLaw

    c = ReactiveController(ControllerConfig(law=SlipLaw(gain=(2.0, 2.0, 2.0)), tactile_timeout=0.05))
    c.set_bounds((0.3, 0.3, 0.3), (0.9, 0.9, 0.9))
    c.set_policy((0.5, 0.5, 0.5), 0.0)
    return c


def case_impossible_forces(rig, count):
    from tic_reactive.slip_law import ReactiveStatus

    c, rng, wrong = _controller(), np.random.default_rng(5), 0
    safe = c.step((1.0, 1.0, 1.0), 0.0, 0.001).command
    choices = [-50.0, -1.0, 1e300, 150.0, math.nan, math.inf, -math.inf]
    for k in range(count):
        f = [1.0, 1.0, 1.0]
        f[k % 3] = choices[k % len(choices)] * (1 + rng.random() if math.isfinite(choices[k % len(choices)]) else 1)
        out = c.step(f, 0.01 + k * 0.01, 0.011 + k * 0.01)
        wrong += out.status is not ReactiveStatus.REJECTED or out.command != safe
    return wrong == 0, f"{count - wrong}/{count} rejected like NaN, last safe command held"


def case_stale_stamps(rig, count):
    from tic_reactive.slip_law import ReactiveStatus

    c, wrong = _controller(), 0
    first = c.step((1.0, 1.0, 1.0), 1.0, 1.001)
    for k in range(count):
        stamp = 1.0 - (k % 2) * 0.004                   # duplicates and older samples
        out = c.step((4.0, 4.0, 4.0), stamp, 1.002)
        wrong += out.status is not ReactiveStatus.STALE_TACTILE or out.command != first.command
    return wrong == 0, f"{count - wrong}/{count} duplicate or out-of-order stamps not used"


# -- bad files, unwritable outputs, recordings (pure, in this process) ------------------------------------
# Each loader a node or the experiment uses, given a good document and the path of a numeric field and of a
# required field in it; every mutation below is applied to each. A case passes when the loader refuses the
# file with the project's error type (tic_common.files.FileFormatError) and the message names the file and
# the field; any other exception is a traceback a user would see.
def _loaders():
    import yaml

    from tic_common.parameters import check_params_files
    from tic_hand_driver.fsr_calibration import FsrCalibration
    from tic_objects.objects import load_object, object_file
    from tic_reactive.calibration import SlipCalibration
    from tic_tracker.marker_layout import MarkerLayout

    def shipped(path):
        return yaml.safe_load(Path(path).read_text())

    def load_object_next_to_its_calibration(path):
        (path.parent / "slip_calibration_cup.yaml").write_text(load_object("cup").slip_calibration_file.read_text())
        return load_object(path)

    fsr = {"fsr_calibration": FsrCalibration.default().to_dict()}
    return {  # name: (good document, load(path), numeric field, required field, a section for a mixed key)
        "object_file": (shipped(object_file("cup")), load_object_next_to_its_calibration,
                        ("marker_layout", "markers", 3, "side_m"), ("physical", "mass_kg"), ("task",)),
        "slip_calibration_file": (SlipCalibration.default().to_dict(), SlipCalibration.load, ("force_scale", 1),
                                  ("force_scale",), ()),
        "fsr_calibration_file": (fsr, FsrCalibration.from_yaml, ("fsr_calibration", "vcc"),
                                 ("fsr_calibration", "r_fixed_ohm"), ("fsr_calibration",)),
        "marker_layout_file": (shipped(ROOT / "src/tic_tracker/config/bundle_cup.yaml"), MarkerLayout.load,
                               ("marker_layout", "markers", 3, "side_m"), ("marker_layout", "markers", 3, "id"),
                               ("marker_layout",)),
        "params_file": ({"node": {"ros__parameters": {"gain": 2.0}}},
                        lambda path: check_params_files(["prog", "--ros-args", "--params-file", str(path)]),
                        None, None, None),
    }


def _field_name(path) -> str:
    return "".join(f"[{p}]" if isinstance(p, int) else (f".{p}" if i else p) for i, p in enumerate(path))


def _set(document, path, value=None, delete=False):
    import copy

    document = copy.deepcopy(document)
    target = document
    for key in path[:-1]:
        target = target[key]
    if delete:
        del target[path[-1]]
    else:
        target[path[-1]] = value
    return document


def _section(document, path):
    for key in path:
        document = document[key]
    return document


# mutation: (document, numeric path, required path, section path) -> (bytes of the file, field the message names)
def _dump(document) -> bytes:
    import yaml

    return yaml.safe_dump(document, sort_keys=False).encode()


FILE_MUTATIONS = {
    "wrong_type": lambda d, num, req, sec: (_dump(_set(d, num, "abc")), _field_name(num)),
    "bool_for_number": lambda d, num, req, sec: (_dump(_set(d, num, True)), _field_name(num)),
    "huge_int": lambda d, num, req, sec: (_dump(_set(d, num, 10**400)), _field_name(num)),
    "inf": lambda d, num, req, sec: (_dump(_set(d, num, math.inf)), _field_name(num)),
    "nan": lambda d, num, req, sec: (_dump(_set(d, num, math.nan)), _field_name(num)),
    "list_for_number": lambda d, num, req, sec: (_dump(_set(d, num, [1.0])), _field_name(num)),
    "missing_required": lambda d, num, req, sec: (_dump(_set(d, req, delete=True)), _field_name(req)),
    "mixed_key_types": lambda d, num, req, sec: (_dump(_set(d, (*sec, 7), "x") if sec else {**d, 7: "x"}),
                                                 _field_name(sec) or "(top level)"),
    "unknown_key": lambda d, num, req, sec: (_dump(_set(d, (*sec, "colour"), 1.0)), _field_name((*sec, "colour"))),
    "binary": lambda d, num, req, sec: (b"\x80\x81\xfe\x00binary" + bytes(range(256)), ""),
    "nul_bytes": lambda d, num, req, sec: (_dump(d) + b"\x00\x00", ""),
    "empty": lambda d, num, req, sec: (b"", ""),
    "not_yaml": lambda d, num, req, sec: (b"key: [unclosed\n", ""),
    "a_list": lambda d, num, req, sec: (b"- 1\n- 2\n", ""),
    "deep_nesting": lambda d, num, req, sec: (b"[" * 5000, ""),
    "alias_bomb": lambda d, num, req, sec: (("a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(
        f"{c}: &{c} [{', '.join(['*' + p] * 12)}]\n" for p, c in zip("abcdefghi", "bcdefghij", strict=True))).encode(),
        ""),
    "folder": lambda d, num, req, sec: (None, ""),
    "device": lambda d, num, req, sec: (Path("/dev/zero"), ""),     # a symlink to it: never read for ever
    "missing_file": lambda d, num, req, sec: (False, ""),
}
FIELD_ONLY = {"wrong_type", "bool_for_number", "huge_int", "inf", "nan", "list_for_number", "missing_required",
              "mixed_key_types", "unknown_key"}


def _check_refusal(load, path, field):
    """(ok, what happened): refused with the project's error naming the file and the field."""
    from tic_common.files import FileFormatError

    try:
        load(path)
    except FileFormatError as error:
        message = str(error)
        named = str(path) in message and (not field or field in message) and "\n" not in message
        return named, "" if named else f"message does not name {'the file' if str(path) not in message else field}" \
            f": {message}"
    except Exception as error:  # noqa: BLE001 - any other type is the traceback this campaign counts
        return False, f"TRACEBACK {type(error).__name__}: {str(error)[:120]}"
    return False, "accepted the bad file"


def case_bad_files(rig, count):
    """Every loader x every mutation of its file: refused, named (file and field), never a traceback."""
    import tempfile

    loaders, failures, tracebacks, total = _loaders(), [], 0, 0
    with tempfile.TemporaryDirectory(prefix="tic_bad_files_") as tmp:
        for loader_name, (good, load, numeric, required, section) in loaders.items():
            for mutation, make in FILE_MUTATIONS.items():
                if mutation in FIELD_ONLY and numeric is None:
                    continue      # a params file's values are rcl's to check (tic_common.parameters)
                folder = Path(tmp) / f"{loader_name}-{mutation}"
                folder.mkdir()
                content, field = make(good, numeric, required, section)
                path = folder / "file.yaml"
                if content is None:
                    path.mkdir()
                elif isinstance(content, Path):
                    path.symlink_to(content)
                elif content is not False:
                    path.write_bytes(content)
                total += 1
                ok, why = _check_refusal(load, path, field)
                tracebacks += why.startswith("TRACEBACK")
                if not ok:
                    failures.append(f"{loader_name}/{mutation}: {why}")
    return not failures, (f"{total - len(failures)}/{total} refused naming file and field, {tracebacks} "
                          f"tracebacks" + (f"; {'; '.join(failures[:4])}" if failures else ""))


def case_bad_json(rig, count):
    """Trial JSONs the experiment resumes from and the report reads: refused and named, never a traceback."""
    import tempfile

    from tic_experiment.report import load_results

    contents = {"binary": b"\x80\xff\x00", "empty": b"", "not_json": b'{"a": 1,}', "huge_int": b'{"seed": ' +
                b"9" * 5000 + b"}", "a_list": b"[1, 2]", "not_a_result": b'{"nonsense": 1}',
                "wrong_types": b'{"experiment": 1, "strategy": [], "object_name": {}, "trial": "x"}',
                "deep": b"[" * 100000}
    failures, tracebacks = [], 0
    for name, content in contents.items():
        with tempfile.TemporaryDirectory(prefix="tic_bad_json_") as tmp:
            path = Path(tmp) / "tic_cup_trial00.json"
            path.write_bytes(content)
            ok, why = _check_refusal(lambda p: load_results(p.parent), path, "")
            tracebacks += why.startswith("TRACEBACK")
            if not ok:
                failures.append(f"{name}: {why}")
    return not failures, (f"{len(contents) - len(failures)}/{len(contents)} trial JSONs refused and named, "
                          f"{tracebacks} tracebacks" + (f"; {'; '.join(failures[:3])}" if failures else ""))


def _outputs(base: Path):
    """Each command or writer that makes an output, as out(path) -> exit code or None (raised otherwise)."""
    from tic_experiment import experiment, report, slip_calibration
    from tic_hand_driver import fsr_calibrate
    from tic_hand_driver.fsr_calibration import FsrCalibration
    from tic_reactive.calibration import SlipCalibration
    from tic_recording.mcap_writer import prepare_output_dir
    from tic_tracker import marker_sheet

    readings = base / "readings.csv"
    readings.write_text("f0_n,f1_n,f2_n,c0,c1,c2\n" + "".join(
        f"{f},{f},{f},{c},{c},{c}\n" for f, c in ((0.5, 200), (1.0, 300), (2.0, 420), (5.0, 600))))
    trials = base / "trials"
    trials.mkdir()
    (trials / "tic_cup_trial00.json").write_text(
        Path(ROOT / "docs/results").glob("tic_cup_trial00.json").__next__().read_text()
        if (ROOT / "docs/results/tic_cup_trial00.json").exists() else "{}")
    return {   # name: (run(target) -> exit code, the target is a folder (True) or a file (False))
        "experiment --out": (lambda target: experiment.main(["--out", str(target), "--rows", "tic", "--objects",
                                                             "cup", "--trials", "1", "--report-only"]), True),
        "fsr_calibrate --out": (lambda target: fsr_calibrate.main(["--from-csv", str(readings), "--out",
                                                                   str(target)]), False),
        "slip_calibration --out-dir": (lambda target: slip_calibration.main(["--object", "cup", "--samples", "2",
                                                                            "--out-dir", str(target)]), True),
        "marker_sheet --out": (lambda target: marker_sheet.main([str(ROOT / "src/tic_tracker/config/bundle_cup.yaml"),
                                                                "--out", str(target)]), False),
        "report folder": (lambda target: report.write_report([], target), True),
        "recording folder": (lambda target: prepare_output_dir(target), True),
        "FsrCalibration.to_yaml": (lambda target: FsrCalibration.default().to_yaml(target), False),
        "SlipCalibration.save": (lambda target: SlipCalibration.default().save(target), False),
    }


def _run_output(run, target):
    """(refused cleanly, message): a non-zero exit with the path on stderr, or the project's error."""
    import contextlib
    import io

    from tic_common.files import OutputError
    from tic_recording.mcap_writer import RecordingStorageError

    stderr = io.StringIO()
    try:
        with contextlib.redirect_stderr(stderr), contextlib.redirect_stdout(io.StringIO()):
            code = run(target)
    except (OutputError, RecordingStorageError) as error:
        return True, str(error)
    except SystemExit as error:
        return error.code not in (0, None), stderr.getvalue().strip()
    except Exception as error:  # noqa: BLE001 - any other exception is a traceback
        return False, f"TRACEBACK {type(error).__name__}: {error}"
    return code not in (0, None), stderr.getvalue().strip() or f"exit {code}, nothing said"


def _partial_files(folder: Path) -> list[str]:
    return [str(p) for p in folder.rglob("*") if p.is_file() and (p.name.endswith(".tmp") or p.stat().st_size == 0)]


def _mount_tmpfs(path: Path, options: str) -> bool:
    import subprocess

    path.mkdir(parents=True, exist_ok=True)
    return os.geteuid() == 0 and subprocess.run(["mount", "-t", "tmpfs", "-o", options, "tmpfs", str(path)],
                                                capture_output=True).returncode == 0


def _umount(path: Path) -> None:
    import subprocess

    subprocess.run(["umount", str(path)], check=False, capture_output=True)


def case_unwritable_outputs(rig, count):
    """Every output under a path whose parent is a file, and (root) on a read-only file system: refused at
    the start with the path named, no traceback, nothing written."""
    import tempfile

    failures, total, mounted = [], 0, False
    with tempfile.TemporaryDirectory(prefix="tic_outputs_") as tmp:
        base = Path(tmp)
        (base / "a_file").write_text("not a folder")
        read_only = base / "ro"
        mounted = _mount_tmpfs(read_only, "ro,size=64k")
        try:
            for name, (run, is_folder) in _outputs(base).items():
                targets = [base / "a_file" / ("out" if is_folder else "out.yaml")]
                if mounted:
                    targets.append(read_only / ("out" if is_folder else "out.yaml"))
                for target in targets:
                    total += 1
                    ok, message = _run_output(run, target)
                    named = str(target) in message or str(target.parent) in message
                    if not (ok and named) or message.startswith("TRACEBACK"):
                        failures.append(f"{name} -> {target}: {message[:160]}")
        finally:
            if mounted:
                _umount(read_only)
    return not failures, (f"{total - len(failures)}/{total} refused naming the path"
                          f"{'' if mounted else ' (no read-only tmpfs: not root)'}"
                          + (f"; {'; '.join(failures[:3])}" if failures else ""))


def case_full_disk(rig, count):
    """A 64 KiB tmpfs filled to the last byte (root), else every fsync failing with ENOSPC: each output is
    refused with 'No space left' and the path, and no partial or 0-byte file is left."""
    import tempfile
    from unittest import mock

    failures, total = [], 0
    with tempfile.TemporaryDirectory(prefix="tic_full_") as tmp:
        base = Path(tmp)
        full = base / "full"
        real = _mount_tmpfs(full, "size=64k")
        try:
            if real:
                with open(full / "filler", "wb", buffering=0) as filler:
                    try:
                        while True:
                            filler.write(b"x" * 1024)
                    except OSError:
                        pass
            else:
                full.mkdir(exist_ok=True)

            def no_space(fd):
                raise OSError(28, "No space left on device")

            patch = mock.patch("tic_common.files.os.fsync", no_space) if not real else mock.patch.dict({})
            with patch:
                for name, (run, is_folder) in _outputs(base).items():
                    target = full / name.replace(" ", "_").replace("-", "") / ("" if is_folder else "out.yaml")
                    total += 1
                    ok, message = _run_output(run, target)
                    if not ok or "No space left" not in message or message.startswith("TRACEBACK"):
                        failures.append(f"{name}: {message[:160]}")
            left = [p for p in _partial_files(full) if not p.endswith("filler")]
            if left:
                failures.append(f"partial files left: {left[:3]}")
        finally:
            if real:
                _umount(full)
    how = "a full 64 KiB tmpfs" if real else "fsync raising ENOSPC (not root: no tmpfs)"
    return not failures, (f"{total - len(failures)}/{total} refused with 'No space left' on {how}, no partial file"
                          + (f"; {'; '.join(failures[:3])}" if failures else ""))


def _small_bag() -> bytes:
    import io

    from mcap.writer import Writer

    buffer = io.BytesIO()
    writer = Writer(buffer)
    writer.start("ros2", "fault_campaign")
    schema = writer.register_schema("std_msgs/msg/String", "ros2msg", b"string data")
    channel = writer.register_channel("/chatter", "cdr", schema)
    for k in range(50):
        text = f"message {k}".encode() + b"\x00"
        writer.add_message(channel, k * 1000, b"\x00\x01\x00\x00" + len(text).to_bytes(4, "little") + text, k * 1000)
    writer.finish()
    return buffer.getvalue()


def case_truncated_bag(rig, count):
    """A closed MCAP file cut by 1 .. count bytes: never reported complete, read without a traceback."""
    import tempfile

    from tic_recording.bag_reader import BagReadError, read_bag

    data, wrong = _small_bag(), []
    with tempfile.TemporaryDirectory(prefix="tic_bag_") as tmp:
        path = Path(tmp) / "rollout.mcap"
        path.write_bytes(data)
        whole = read_bag(path)
        if not whole.complete or len(whole["/chatter"]) != 50:
            wrong.append("the whole file is not read as complete with its 50 messages")
        for cut in range(1, min(count, len(data)) + 1):
            path.write_bytes(data[:-cut])
            try:
                bag = read_bag(path)
                if bag.complete or not bag.problem:
                    wrong.append(f"cut by {cut} bytes: reported complete")
            except BagReadError:
                pass                    # cut into the header: not a recording, said so
            except Exception as error:  # noqa: BLE001 - a traceback
                wrong.append(f"cut by {cut} bytes: TRACEBACK {type(error).__name__}: {error}")
    return not wrong, (f"{count - len(wrong)}/{count} cut files not complete, no traceback"
                       + (f"; {'; '.join(wrong[:3])}" if wrong else ""))


def case_bag_folder(rig, count):
    """A folder (with and without recordings in it) given as a bag: a message saying it is a folder."""
    import tempfile

    from tic_recording.bag_reader import read_bag

    wrong = []
    with tempfile.TemporaryDirectory(prefix="tic_bag_dir_") as tmp:
        folder = Path(tmp) / "recordings"
        folder.mkdir()
        for fill in (False, True):
            if fill:
                (folder / "a_rollout00.mcap").write_bytes(_small_bag())
            ok, why = _check_refusal_any(read_bag, folder, "is a folder")
            if not ok:
                wrong.append(why)
    return not wrong, "a folder as bag: 'is a folder, not a recording' (with an example file when it has one)" + (
        f"; {'; '.join(wrong)}" if wrong else "")


def _check_refusal_any(load, path, fragment):
    from tic_recording.bag_reader import BagReadError

    try:
        load(path)
    except BagReadError as error:
        return fragment in str(error) and str(path) in str(error), str(error)
    except Exception as error:  # noqa: BLE001
        return False, f"TRACEBACK {type(error).__name__}: {error}"
    return False, "accepted"


CASES = {   # name: (function, count, needs the serial rig, in the fast subset)
    "fsr_garbage": (case_fsr_garbage, 50, True, False),
    "fsr_bad_checksum": (case_fsr_bad_checksum, 100, True, True),
    "fsr_fuzz": (case_fsr_fuzz, 500, True, False),
    "fsr_oversized": (case_fsr_oversized, 20, True, False),
    "hand_long_field": (case_hand_long_field, 100, True, True),
    "hand_garbage": (case_hand_garbage, 200, True, False),
    "hand_unplug": (case_hand_unplug, 3, True, False),
    "fsr_unplug": (case_fsr_unplug, 3, True, True),
    "firmware_reboot": (case_firmware_reboot, 3, True, False),
    "fsr_future_line": (case_fsr_future_line, 3, True, True),
    "fsr_clock_slow": (case_fsr_clock_slow, 1, True, False),
    "fsr_clock_step_back": (case_fsr_clock_step_back, len(STEP_BACK_SIZES_MS), True, False),
    "bad_commands": (case_bad_commands, 200, True, True),
    "command_burst": (case_command_burst, 200, True, False),
    "silent_hand": (case_silent_hand, 1, True, False),
    "handshake_failed": (case_handshake_failed, 1, True, False),
    "impossible_forces": (case_impossible_forces, 1000, False, True),
    "stale_stamps": (case_stale_stamps, 1000, False, True),
    "bad_files": (case_bad_files, 1, False, True),
    "bad_json": (case_bad_json, 1, False, True),
    "unwritable_outputs": (case_unwritable_outputs, 1, False, True),
    "full_disk": (case_full_disk, 1, False, True),
    "truncated_bag": (case_truncated_bag, 200, False, True),
    "bag_folder": (case_bag_folder, 2, False, True),
}


def run(names, workdir: Path, domain: int, out=print) -> list[Outcome]:
    results = []
    for name in names:
        fn, count, serial, _ = CASES[name]
        rig = None
        try:
            if serial:
                rig = Rig(workdir / name, domain)
                if not rig.wait_ok(15.0):
                    results.append(Outcome(name, count, f"never OK before the fault (status {rig.status()})", False))
                    continue
            ok, behaviour = fn(rig, count)
            results.append(Outcome(name, count, behaviour, ok))
        except Exception as error:  # noqa: BLE001 - a case that breaks is reported as a failure, not a crash
            results.append(Outcome(name, count, f"case raised {type(error).__name__}: {error}", False))
        finally:
            if rig is not None:
                rig.close()
        out(f"  {name}: {'PASS' if results[-1].ok else 'FAIL'}")
    return results


def table(results, markdown=False) -> str:
    rows = [(r.case, str(r.count), r.behaviour, "PASS" if r.ok else "FAIL") for r in results]
    if markdown:
        return "\n".join(["| case | count | behaviour | verdict |", "|---|---|---|---|"] +
                         [f"| {' | '.join(row)} |" for row in rows])
    width = [max(len(row[i]) for row in rows + [("case", "count", "behaviour", "verdict")]) for i in range(4)]
    width[2] = min(width[2], 110)
    fmt = f"{{:<{width[0]}}}  {{:>{width[1]}}}  {{:<{width[2]}}}  {{}}"
    return "\n".join([fmt.format("case", "count", "behaviour", "verdict")] + [fmt.format(*row) for row in rows])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--cases", default="all", help=f"comma-separated, 'all' or 'fast'; of: {', '.join(CASES)}")
    p.add_argument("--domain", type=int, default=None, help="ROS domain for the driver (default: 150 + pid %% 50)")
    p.add_argument("--workdir", type=Path, default=None, help="where the ptys live (default: a temp folder)")
    p.add_argument("--markdown", action="store_true", help="print the table as Markdown")
    p.add_argument("--verbose", action="store_true", help="show the driver's INFO log lines too")
    args = p.parse_args(argv)
    if not args.verbose:
        from rclpy.logging import LoggingSeverity, set_logger_level

        set_logger_level("hand_driver", LoggingSeverity.WARN)
    if args.cases == "all":
        names = list(CASES)
    elif args.cases == "fast":
        names = [n for n, c in CASES.items() if c[3]]
    else:
        names = [n.strip() for n in args.cases.split(",") if n.strip()]
        unknown = [n for n in names if n not in CASES]
        if unknown:
            print(f"fault_campaign: unknown case(s) {unknown}; allowed: {', '.join(CASES)}", file=sys.stderr)
            return 2
    import tempfile

    domain = args.domain if args.domain is not None else 150 + os.getpid() % 50
    with tempfile.TemporaryDirectory(prefix="tic_faults_") as tmp:
        results = run(names, args.workdir or Path(tmp), domain)
    print(table(results, args.markdown))
    return 0 if all(r.ok for r in results) else 1


if __name__ == "__main__":
    sys.exit(main())
