"""hand_driver in-process (private rclpy context) against the emulated firmware and FSR board on ptys.

Every wait is bounded; timeouts are short so that the whole module stays within a few tens of seconds.
"""

import math
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy  # noqa: E402

from tic_hand_driver import artichoke as ak  # noqa: E402
from tic_hand_driver import emulators as em  # noqa: E402
from tic_hand_driver.driver_node import HandDriverNode  # noqa: E402
from tic_hand_driver.fsr_calibration import FsrCalibration  # noqa: E402
from tic_hand_driver.protocol import LineFault  # noqa: E402
from tic_msgs.msg import GraspBounds, HandCommand, HandState, Tactile  # noqa: E402
from tic_msgs.srv import ResetGrasp  # noqa: E402

pytestmark = pytest.mark.ros

RELIABLE_10 = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=10)
LATCHED_1 = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=1,
                       durability=DurabilityPolicy.TRANSIENT_LOCAL)

# Timeouts shortened for the tests, but with room for the GIL stalls of a loaded 2-core machine
# (a 0.4 s stall of the emulator thread was seen in CI with stale_timeout 0.15 s).
FAST = {
    "banner_timeout": 1.0, "reply_timeout": 3.0, "stale_timeout": 0.6, "fault_timeout": 1.5,
    "drop_confirm_time": 0.3, "status_period": 0.05, "reconnect_backoff_min": 0.05,
    "reconnect_backoff_max": 0.2,
}


class Probe(Node):
    """What any downstream node sees: the conventions' QoS on the hand's topics."""

    def __init__(self, context):
        super().__init__("probe", context=context)
        self.lock = threading.Lock()
        self.states, self.tactile, self.bounds = [], [], []
        self.create_subscription(HandState, "hand/state", lambda m: self._add(self.states, m), RELIABLE_10)
        self.create_subscription(Tactile, "tactile", lambda m: self._add(self.tactile, m), RELIABLE_10)
        self.create_subscription(GraspBounds, "hand/grasp_bounds", lambda m: self._add(self.bounds, m), LATCHED_1)
        self.command_pub = self.create_publisher(HandCommand, "hand/command", RELIABLE_10)
        self.reset_client = self.create_client(ResetGrasp, "hand/reset_grasp")

    def _add(self, bucket, msg):
        with self.lock:
            bucket.append((time.monotonic(), msg))

    def last(self, bucket):
        with self.lock:
            return bucket[-1][1] if bucket else None

    def count_since(self, bucket, t0, pred=lambda m: True):
        with self.lock:
            return sum(1 for t, m in bucket if t >= t0 and pred(m))

    def command(self, stroke):
        msg = HandCommand()
        msg.stroke = [float(x) for x in stroke]
        self.command_pub.publish(msg)

    def reset(self, confirmed=False, timeout=3.0):
        assert self.reset_client.wait_for_service(timeout_sec=timeout)
        request = ResetGrasp.Request()
        request.operator_confirmed = confirmed
        future = self.reset_client.call_async(request)
        deadline = time.monotonic() + timeout
        while not future.done() and time.monotonic() < deadline:
            time.sleep(0.01)
        assert future.done(), "reset_grasp did not answer"
        return future.result()


class Rig:
    def __init__(self, ros, tmp_path, hand_kwargs=None, **params):
        self.ros = ros
        hand_kwargs = {"demo_moves": False, **(hand_kwargs or {})}
        self.firmware = em.ArtichokeEmulator(tmp_path / "ttyHAND", **hand_kwargs).start()
        self.board = em.FsrBoardEmulator(tmp_path / "ttyFSR").start()
        self.board.force[:] = [1.0, 2.0, 0.5]
        overrides = {"hand_port": str(tmp_path / "ttyHAND"), "fsr_port": str(tmp_path / "ttyFSR"), **FAST, **params}
        self.driver = ros.add(HandDriverNode(
            context=ros.context, parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()]))
        self.probe = ros.add(Probe(ros.context))

    def ok(self):
        s = self.probe.last(self.probe.states)
        return s is not None and s.status == HandState.STATUS_OK

    def close(self):
        self.driver.close()
        self.firmware.stop()
        self.board.stop()


@pytest.fixture
def rig_factory(ros_context, tmp_path):
    rigs = []

    def make(**kwargs):
        rig = Rig(ros_context, tmp_path, **kwargs)
        rigs.append(rig)
        return rig

    yield make
    for rig in rigs:
        rig.close()


def test_streams_at_arrival_rate_and_activation_holds_the_measured_position(rig_factory, wait):
    rig = rig_factory()
    assert wait(rig.ok, 6.0), f"never OK: {rig.probe.last(rig.probe.states)}"
    # the first finger lines hold the fingers where they are (command = state on activation)
    assert wait(lambda: len(rig.firmware.finger_commands()) >= 3, 5.0)
    first = rig.firmware.finger_commands()[:3]
    expected = {f"F{i} P{round(raw * 100 / 1023)} S200" for i, raw in enumerate((300, 400, 500))}
    assert set(first) == expected
    assert all(chunk.count(b"\n") == 1 for chunk in rig.firmware.received)   # never merged by the firmware
    # rates: one hand/state per position line, one tactile per FSR line (measured side by side)
    t0, hand0, fsr0 = time.monotonic(), rig.firmware.samples_sent, rig.board.sent
    time.sleep(1.0)
    hand_n, fsr_n = rig.firmware.samples_sent - hand0, rig.board.sent - fsr0
    states = rig.probe.count_since(rig.probe.states, t0)
    tactile = rig.probe.count_since(rig.probe.tactile, t0)
    assert states == pytest.approx(hand_n, rel=0.15) and tactile == pytest.approx(fsr_n, rel=0.15)
    # forces through the calibration: the emulated sensors follow the default curve exactly
    force = np.array(rig.probe.last(rig.probe.tactile).force)
    assert force == pytest.approx([1.0, 2.0, 0.5], rel=0.03)
    state = rig.probe.last(rig.probe.states)
    assert np.array(state.stroke) == pytest.approx(
        ak.StrokeMap().raw_to_stroke(np.array([300, 400, 500, 600, 700])), abs=0.01)


def test_commands_reach_the_mapped_fingers(rig_factory, wait):
    rig = rig_factory(finger_map=[2, 0, 4])
    assert wait(rig.ok, 6.0)
    target = np.array([0.2, 0.5, 0.8])

    def arrived():
        rig.probe.command(target)
        s = rig.probe.last(rig.probe.states)
        return s is not None and np.allclose(s.stroke, target, atol=0.02)

    assert wait(arrived, 4.0), rig.probe.last(rig.probe.states)
    p = ak.StrokeMap().to_position(target)               # thumb -> firmware 2, index -> 0, middle -> 4
    fw = rig.firmware.target
    assert [fw[2], fw[0], fw[4]] == [x * 1023 // 100 for x in p]
    assert fw[1] == 400 and fw[3] == 600                  # the unmapped fingers were never commanded
    assert np.array(rig.probe.last(rig.probe.states).commanded_stroke) == pytest.approx(target, abs=0.01)


def test_nan_and_out_of_range_commands_keep_the_last_safe_command(rig_factory, wait):
    rig = rig_factory()
    assert wait(rig.ok, 6.0)

    def forwarded():
        rig.probe.command([0.4, 0.4, 0.4])           # repeated: the first may precede discovery
        return np.all(rig.firmware.target[:3] == 42 * 1023 // 100)
    assert wait(forwarded, 3.0)
    time.sleep(0.1)
    n = len(rig.firmware.finger_commands())
    for bad in ([math.nan, 0.4, 0.4], [0.4, 1.5, 0.4], [0.4, 0.4, -0.2], [math.inf, 0.0, 0.0]):
        rig.probe.command(bad)
    time.sleep(0.3)
    assert len(rig.firmware.finger_commands()) == n
    assert np.array(rig.probe.last(rig.probe.states).commanded_stroke) == pytest.approx([0.4] * 3, abs=0.01)


def test_bad_lines_dropped_and_stream_continues(rig_factory, wait):
    rig = rig_factory()
    assert wait(rig.ok, 6.0)
    # counted from here: the driver may have joined either stream mid-line when it opened the port
    # (a PARTIAL line, seen in CI under load), which is right and not what this test is about
    fsr_before, hand_before = dict(rig.driver.core.fsr.rejected), dict(rig.driver.core.hand.rejected)

    def new_faults(now, before):
        return {fault: n - before.get(fault, 0) for fault, n in now.items() if n > before.get(fault, 0)}
    for junk in (b"\xff\xfe\x00garbage\r\n", b"12,1,2\r\n", b"123,4" + b"5" * 600 + b"\r\n", b"1,2,3,4*00\r\n"):
        rig.board.write(junk)
    rig.firmware.write(b"1,2,3\r\n")
    rig.firmware.write(b"1,2,3,4,5,6\r\n")
    rig.firmware.write(b"9999,1,1,1,1\r\n")
    t0 = time.monotonic()
    assert wait(lambda: rig.probe.count_since(rig.probe.tactile, t0) > 50, 6.0)
    assert new_faults(rig.driver.core.fsr.rejected, fsr_before) == {
        LineFault.GARBAGE: 1, LineFault.MISSING_CHECKSUM: 1, LineFault.OVERSIZED: 1, LineFault.BAD_CHECKSUM: 1}
    assert new_faults(rig.driver.core.hand.rejected, hand_before) == {LineFault.WRONG_FIELD_COUNT: 2,
                                                                      LineFault.OUT_OF_RANGE: 1}
    with rig.probe.lock:
        forces = np.array([m.force for _, m in rig.probe.tactile])
    assert np.all(np.isfinite(forces)) and np.all(np.abs(forces - [1.0, 2.0, 0.5]) < 0.05)
    assert rig.ok()


def test_stale_tactile_holds_commands_and_reports(rig_factory, wait):
    rig = rig_factory()
    assert wait(rig.ok, 6.0)
    rig.board.paused = True
    assert wait(lambda: (s := rig.probe.last(rig.probe.states)) is not None
                and s.status == HandState.STATUS_STALE and "FSR board" in s.message, 2.0)
    n = len(rig.firmware.finger_commands())
    rig.probe.command([0.7, 0.7, 0.7])
    time.sleep(0.2)
    assert len(rig.firmware.finger_commands()) == n           # not forwarded while stale
    rig.board.paused = False
    assert wait(rig.ok, 5.0)

    def forwarded():
        rig.probe.command([0.7, 0.7, 0.7])
        return len(rig.firmware.finger_commands()) > n
    assert wait(forwarded, 5.0)



@pytest.mark.parametrize("step_ms", [-300, -900, -60, -5000])
def test_board_clock_stepping_back_is_flagged_and_no_sample_stamped_early(rig_factory, wait, step_ms):
    # issue 23: a 300 ms step back stamped 382 samples 300 ms early while hand/state said OK, and
    # CLOCK_FAULT came 3.3 s later. Now: detected at the first line after the step (bound 0.2 s),
    # CLOCK_FAULT on hand/state, and no sample stamped more than 50 ms before the emulator sent it.
    rig = rig_factory()
    assert wait(rig.ok, 6.0)
    stamped = []
    clock = rig.driver.core.clock
    original = clock.stamp

    def recording_stamp(board_ms, host_time):
        stamp = original(board_ms, host_time)
        stamped.append((board_ms, stamp))
        return stamp
    clock.stamp = recording_stamp
    time.sleep(1.5)                                   # a settled estimate before the step
    # up for longer than the step (from under it, millis() would wrap: a jump forward)
    assert wait(lambda: rig.board._board_ms(time.monotonic()) > -step_ms + 1000.0, 10.0)
    t_step = time.monotonic()
    rig.board.step_clock(step_ms)
    assert wait(lambda: rig.probe.count_since(rig.probe.states, t_step,
                                              lambda m: m.status == HandState.STATUS_CLOCK_FAULT) > 0, 3.0)
    time.sleep(1.5)
    clock.stamp = original
    events = [t for t, what in clock._events if "stepped back" in what]
    # beyond reset_jump_s (1 s) with no banner: taken for a reboot whose banner was lost, flagged alike
    assert (clock.steps_back, clock.resets) == ((1, 0) if step_ms > -1000 else (0, 1)) and events
    assert events[0] - t_step <= 0.2, f"detected {events[0] - t_step:.3f} s after the step"
    with rig.probe.lock:
        shown = next(t for t, m in rig.probe.states if t >= t_step and m.status == HandState.STATUS_CLOCK_FAULT)
        message = next(m.message for t, m in rig.probe.states if m.status == HandState.STATUS_CLOCK_FAULT)
    assert "stepped back" in message
    # on hand/state within 0.2 s on a quiet machine; the bound allows DDS and GIL delays of a loaded one
    assert shown - t_step <= 1.0, f"CLOCK_FAULT on hand/state {shown - t_step:.3f} s after the step"
    pairs = rig.board.send_times(stamped)
    assert len(pairs) > 200
    early = pairs[:, 0] - (pairs[:, 1])               # send time (monotonic) - stamp (monotonic)
    assert early.max() <= 0.050, f"a sample stamped {early.max() * 1e3:.1f} ms before it was sent"
    assert wait(rig.ok, 3.0)                          # OK again once the fault's hold time has passed



def test_reflex_in_process_runs_the_law_on_the_reader_thread_and_drives_the_fingers(rig_factory, wait):
    # reflex_in_process: FSR line -> law -> finger line in the driver's process; the law's topics as
    # reactive_node publishes them; hand/command from others is not listened to
    from tic_msgs.msg import PolicyCommand, ReactiveState
    rig = rig_factory(grasp_stroke=[0.5, 0.55, 0.6], reflex_in_process=True, policy_timeout=5.0)
    probe = rig.probe
    states, commands, tactile = {}, {}, {}

    def keep(store):
        def cb(msg):
            with probe.lock:
                store[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = msg
        return cb
    probe.create_subscription(ReactiveState, "reactive/state", keep(states), RELIABLE_10)
    probe.create_subscription(HandCommand, "hand/command", keep(commands), RELIABLE_10)
    probe.create_subscription(Tactile, "tactile", keep(tactile), RELIABLE_10)
    policy_pub = probe.create_publisher(PolicyCommand, "policy/command", RELIABLE_10)
    assert wait(rig.ok, 6.0)
    lower = np.clip(np.array([0.5, 0.55, 0.6]) - 0.24, 0, 1)          # hold - hold_margin
    upper = np.minimum(lower + 0.55, 1.0)
    u_p = lower + 0.05
    n_lines = len(rig.firmware.finger_commands())
    assert wait(lambda: (policy_pub.publish(PolicyCommand(stroke=u_p.tolist())) or
                         sum(1 for m in list(states.values()) if m.status == 0) > 30), 10.0)
    assert probe.count_subscribers("hand/command") == 1                 # the probe only: not the driver
    with probe.lock:
        ok = [(k, m) for k, m in states.items() if m.status == 0 and k in tactile and k in commands]
    assert len(ok) > 20
    scale = 5.0                                                          # the installed default calibration
    for key, state in ok:
        f = np.asarray(tactile[key].force)
        expected = np.clip(u_p + 2.0 * (np.exp(-np.sum((f / scale) ** 2)) - 0.25), lower, upper)   # eqs. 6-9
        np.testing.assert_allclose(state.u, expected, atol=1e-12)
        np.testing.assert_allclose(commands[key].stroke, expected, atol=1e-12)
    # the board's 1.0/2.0/0.5 N is a weak grip (alpha 0.81): the law closes, the firmware gets lines
    assert wait(lambda: len(rig.firmware.finger_commands()) > n_lines, 3.0)
    assert np.all(np.asarray(ok[-1][1].u) > u_p)


def test_silent_hand_faults_with_emergency_stop(rig_factory, wait):
    rig = rig_factory()
    assert wait(rig.ok, 6.0)
    rig.firmware.streaming_paused = True
    assert wait(lambda: rig.firmware.estops == 1, 3.0)
    assert wait(lambda: rig.probe.last(rig.probe.states).status == HandState.STATUS_FAULT, 1.0)
    rig.firmware.streaming_paused = False
    time.sleep(0.2)
    assert rig.probe.last(rig.probe.states).status == HandState.STATUS_FAULT     # latched
    assert not rig.probe.reset(confirmed=False).success
    assert rig.probe.reset(confirmed=True).success
    assert wait(rig.ok, 5.0)


def test_hand_port_lost_and_back_reconnects(rig_factory, wait):
    rig = rig_factory()
    assert wait(rig.ok, 6.0)
    rig.firmware.unplug()
    assert wait(lambda: rig.probe.last(rig.probe.states).status == HandState.STATUS_DISCONNECTED, 5.0)
    time.sleep(0.4)
    received = len(rig.firmware.received)
    rig.firmware.replug()                 # reboots; research mode is still on (EEPROM), demo off
    assert wait(lambda: rig.firmware.boots == 4, 3.0)          # power-up and reset-on-open, twice
    assert wait(rig.ok, 6.0)
    toggles = [c for c in rig.firmware.received[received:] if c in (b"A0\n", b"A10\n")]
    assert toggles == []                              # no blind toggle: research mode was still on
    assert rig.firmware.research_on

    def moved():
        rig.probe.command([0.6, 0.6, 0.6])
        s = rig.probe.last(rig.probe.states)
        return np.allclose(s.stroke, 0.6, atol=0.02)
    assert wait(moved, 4.0)


def test_reset_grasp_bounds_and_drop(rig_factory, wait, ros_context):
    rig = rig_factory()
    assert wait(rig.ok, 6.0)
    response = rig.probe.reset()
    assert response.success, response.message
    measured = np.array(rig.probe.last(rig.probe.states).stroke)
    assert np.array(response.grasp_stroke) == pytest.approx(measured, abs=0.01)
    late = ros_context.add(Probe(ros_context.context))                # a late subscriber still gets the bounds
    assert wait(lambda: late.last(late.bounds) is not None, 3.0)
    bounds = late.last(late.bounds)
    contact = np.clip(np.array(response.grasp_stroke) - 0.24, 0.0, 1.0)      # hold_margin default
    assert np.array(bounds.lower) == pytest.approx(contact)
    assert np.array(bounds.upper) == pytest.approx(np.minimum(contact + 0.55, 1.0))
    assert np.array(bounds.hold) == pytest.approx(response.grasp_stroke)     # the hold, as sim_hand sends it
    time.sleep(0.1)                                           # contact seen (1 N, 2 N, 0.5 N)
    rig.board.force[:] = 0.0                                  # the object falls out
    time.sleep(0.5)
    refused = rig.probe.reset()
    assert not refused.success and "operator_confirmed" in refused.message
    rig.board.force[:] = [1.0, 1.0, 1.0]                      # the operator puts it back
    assert wait(lambda: min(rig.probe.last(rig.probe.tactile).force) > 0.5, 5.0)
    assert rig.probe.reset(confirmed=True).success


def test_shutdown_sends_emergency_stop(rig_factory, wait):
    rig = rig_factory()
    assert wait(rig.ok, 6.0)
    rig.driver.close()
    assert wait(lambda: rig.firmware.estops == 1, 1.0)
    assert rig.firmware.received[-1] == b"A5\n"


@pytest.mark.parametrize("name, value, match", [
    ("finger_map", [0, 0, 1], "finger_map"),
    ("fault_timeout", 0.1, "must exceed stale_timeout"),
    ("fsr_port", "/tmp/same", "must differ from hand_port"),
    ("grasp_stroke", [0.5, -1.0, 0.5], "grasp_stroke"),
])
def test_bad_parameters_name_the_value(ros_context, name, value, match):
    overrides = {"hand_port": "/tmp/same", "fsr_port": "/tmp/other", **FAST, name: value}
    with pytest.raises(ValueError, match=match):
        HandDriverNode(context=ros_context.context,
                       parameter_overrides=[Parameter(k, value=v) for k, v in overrides.items()])


def test_fixed_rig_grasp_stroke_publishes_bounds_at_start(ros_context, tmp_path):
    # the documented fixed-rig setting: the node starts, and the latched bounds come from the
    # hold stroke through the same rule as a registered grasp (lower = hold - hold_margin)
    hold = [0.6, 0.5, 0.7]
    node = ros_context.add(HandDriverNode(context=ros_context.context, parameter_overrides=[
        Parameter("hand_port", value=str(tmp_path / "none1")), Parameter("fsr_port", value=str(tmp_path / "none2")),
        Parameter("grasp_stroke", value=hold), Parameter("hold_margin", value=0.2),
        Parameter("stroke_span", value=0.5)]))
    probe = ros_context.add(Probe(ros_context.context))
    deadline = time.monotonic() + 5.0
    while not probe.bounds and time.monotonic() < deadline:
        time.sleep(0.02)
    node.close()
    assert probe.bounds, "no latched hand/grasp_bounds"
    b = probe.last(probe.bounds)
    np.testing.assert_allclose(b.hold, hold)
    np.testing.assert_allclose(b.lower, np.array(hold) - 0.2, atol=1e-9)
    np.testing.assert_allclose(b.upper, np.minimum(np.array(hold) - 0.2 + 0.5, 1.0), atol=1e-9)
    assert b.header.stamp.sec > 0


class _SlowPort:
    """Stands in for the hand's SerialLink: every other write blocks 15 ms before its bytes leave
    (a full tty buffer, a GIL stall), and the time each write completed is kept."""

    connected = True

    def __init__(self):
        self.times, self.lines = [], []

    def write_line(self, text):
        if len(self.lines) % 2 == 0:
            time.sleep(0.015)
        self.times.append(time.monotonic())
        self.lines.append(text)
        return True

    def stop(self):
        pass


def test_command_spacing_is_kept_between_the_writes_not_the_decisions(ros_context, tmp_path):
    from tic_hand_driver import fsr_board

    node = ros_context.add(HandDriverNode(context=ros_context.context, parameter_overrides=[
        Parameter("hand_port", value=str(tmp_path / "none1")), Parameter("fsr_port", value=str(tmp_path / "none2")),
        Parameter("command_period", value=0.02)]))
    node.hand_link.stop()
    node.fsr_link.stop()
    port = node.hand_link = _SlowPort()
    core = node.core
    core.on_hand_link(True, "test", time.monotonic())
    core.on_fsr_link(True, "test", time.monotonic())
    for line in ["Open Bionics - Artichoke V1.10"] + ["300,400,500,600,700"] * 3:
        node._on_hand_line(line, time.monotonic())
    node._on_tick()
    assert core.session.streaming
    board_ms, k = 1000, 0
    end = time.monotonic() + 0.8
    while time.monotonic() < end:
        node._on_hand_line("300,400,500,600,700", time.monotonic())
        board_ms += 5
        node._on_fsr_line(fsr_board.format_sample(board_ms, [300, 300, 300]), time.monotonic())
        k += 1
        node._on_command(HandCommand(stroke=[0.2 + 0.1 * (k % 5)] * 3))   # always a finger due
        node._on_tick()
        time.sleep(0.002)
    node.close()
    finger = [t for t, line in zip(port.times, port.lines, strict=True) if line.startswith("F")]
    assert len(finger) >= 10, port.lines
    gaps = np.diff(port.times)
    # the spacing holds between the moments lines left, whatever the delay between deciding and writing
    assert gaps.min() >= 0.02 - 1e-6, np.round(np.sort(gaps)[:5] * 1e3, 2)


def test_bad_calibration_file_is_reported(ros_context, tmp_path):
    path = tmp_path / "fsr.yaml"
    path.write_text("fsr_calibration: {vcc: 5.0}\n")
    with pytest.raises(ValueError, match=r"fsr_calibration_file.*fsr.yaml: fsr_calibration.r_fixed_ohm is missing"):
        HandDriverNode(context=ros_context.context, parameter_overrides=[
            Parameter("hand_port", value="/tmp/a"), Parameter("fsr_port", value="/tmp/b"),
            Parameter("fsr_calibration_file", value=str(path))])
    FsrCalibration.default().to_yaml(path)                    # a valid file is accepted
    node = HandDriverNode(context=ros_context.context, parameter_overrides=[
        Parameter("hand_port", value=str(tmp_path / "none1")), Parameter("fsr_port", value=str(tmp_path / "none2")),
        Parameter("fsr_calibration_file", value=str(path))])
    node.close()
    node.destroy_node()


# -- whole process ---------------------------------------------------------------------------------------

def _driver_process(*ros_args):
    import subprocess
    return subprocess.Popen([sys.executable, "-m", "tic_hand_driver.driver_node", "--ros-args", *ros_args],
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


@pytest.mark.graph
def test_process_stops_motors_and_exits_cleanly_on_sigint(tmp_path, wait):
    import signal
    with em.ArtichokeEmulator(tmp_path / "ttyHAND", demo_moves=False) as firmware, \
            em.FsrBoardEmulator(tmp_path / "ttyFSR"):
        proc = _driver_process("-p", f"hand_port:={tmp_path / 'ttyHAND'}", "-p", f"fsr_port:={tmp_path / 'ttyFSR'}",
                               "-p", "banner_timeout:=1.0")
        try:
            assert wait(lambda: len(firmware.finger_commands()) >= 3 or proc.poll() is not None, 15.0)
            assert proc.poll() is None, proc.communicate()[1]
            proc.send_signal(signal.SIGINT)
            _, err = proc.communicate(timeout=10)
        finally:
            if proc.poll() is None:
                proc.kill()
                proc.communicate()
        assert proc.returncode == 0, err
        assert "Traceback" not in err
        assert wait(lambda: firmware.estops == 1, 1.0)          # A5 on the way out
        assert firmware.received[-1] == b"A5\n"


@pytest.mark.graph
def test_process_with_bad_parameter_says_what_is_wrong(tmp_path):
    proc = _driver_process("-p", "finger_map:=[0,0,1]")
    _, err = proc.communicate(timeout=20)
    assert proc.returncode == 1
    assert "parameter 'finger_map' = [0, 0, 1] is invalid: 3 distinct firmware fingers in 0..4" in err
    assert "Traceback" not in err


def test_example_params_file_matches_the_declared_parameters(ros_context, tmp_path):
    import yaml

    from tic_hand_driver.driver_node import _PARAMS
    path = Path(__file__).resolve().parents[1] / "config" / "hand_driver.yaml"
    params = yaml.safe_load(path.read_text())["hand_driver"]["ros__parameters"]
    assert set(params) == {p.name for p in _PARAMS}                  # documented = declared, both ways
    defaults = {p.name: p.default for p in _PARAMS}
    assert {k: v for k, v in params.items() if k not in ("hand_port", "fsr_port")} == \
        {k: v for k, v in defaults.items() if k not in ("hand_port", "fsr_port")}
    params.update(hand_port=str(tmp_path / "h"), fsr_port=str(tmp_path / "f"))
    node = HandDriverNode(context=ros_context.context,
                          parameter_overrides=[Parameter(k, value=v) for k, v in params.items()])
    node.close()
    node.destroy_node()
