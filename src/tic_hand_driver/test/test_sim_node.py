"""In-process ROS tests of sim_hand (private rclpy Context, executor thread, bounded waits)."""

import os
import subprocess
import sys
import threading
import time

import numpy as np
import pytest

pytestmark = pytest.mark.ros

rclpy = pytest.importorskip("rclpy")
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy, qos_profile_sensor_data  # noqa: E402
from sensor_msgs.msg import CameraInfo, Image  # noqa: E402

from tic_hand_driver.sim_node import LATCHED_1, RELIABLE_10, SimHandNode  # noqa: E402
from tic_msgs.msg import GraspBounds, HandCommand, HandState, SimTruth, Tactile  # noqa: E402
from tic_msgs.srv import ResetGrasp  # noqa: E402


class Probe:
    """A test node that records what sim_hand publishes (arrival times per topic)."""

    def __init__(self, ros, camera=True):
        self.node = ros.add(rclpy.create_node("probe", context=ros.context))
        self.lock = threading.Lock()
        self.arrivals = {}
        self.last = {}
        topics = [("tactile", Tactile, RELIABLE_10), ("hand/state", HandState, RELIABLE_10),
                  ("sim/truth", SimTruth, RELIABLE_10), ("hand/grasp_bounds", GraspBounds, LATCHED_1)]
        if camera:
            topics += [("camera/image_raw", Image, qos_profile_sensor_data),
                       ("camera/camera_info", CameraInfo, qos_profile_sensor_data)]
        for topic, kind, qos in topics:
            self.node.create_subscription(kind, topic, self._recorder(topic), qos)
        self.command_pub = self.node.create_publisher(HandCommand, "hand/command", RELIABLE_10)
        self.reset = self.node.create_client(ResetGrasp, "hand/reset_grasp")

    def _recorder(self, topic):
        def record(msg):
            with self.lock:
                self.arrivals.setdefault(topic, []).append(time.monotonic())
                self.last[topic] = msg
        return record

    def count(self, topic):
        with self.lock:
            return len(self.arrivals.get(topic, []))

    def rate(self, topic, since):
        with self.lock:
            times = [t for t in self.arrivals.get(topic, []) if t >= since]
        return (len(times) - 1) / (times[-1] - times[0]) if len(times) > 2 else 0.0

    def command(self, stroke):
        msg = HandCommand()
        msg.stroke = [float(v) for v in stroke]
        self.command_pub.publish(msg)

    def call_reset(self, wait, operator_confirmed):
        assert self.reset.wait_for_service(timeout_sec=5.0)
        request = ResetGrasp.Request()
        request.operator_confirmed = operator_confirmed
        future = self.reset.call_async(request)
        assert wait(future.done, 5.0), "hand/reset_grasp did not answer within 5 s"
        return future.result()


def make_sim(ros, **overrides):
    defaults = {"randomise": False, "seed": 1}
    defaults.update(overrides)
    params = [Parameter(name, value=value) for name, value in defaults.items()]
    return ros.add(SimHandNode(context=ros.context, parameter_overrides=params))


def test_topics_at_roughly_the_configured_rates(ros_context, wait):
    rate = 100.0
    sim = make_sim(ros_context, tactile_rate_hz=rate, camera_rate_hz=30.0)
    probe = Probe(ros_context)
    # (the camera is a fresh interpreter importing rclpy, numpy and OpenCV: 1-2 s idle, tens of seconds
    # with the shared machine's load average at 30)
    assert wait(lambda: probe.count("tactile") > 5 and probe.count("camera/image_raw") > 2, 60.0), \
        (probe.count("tactile"), probe.count("camera/image_raw"), sim._camera._process.poll())
    start, ticks_before, lag_before = time.monotonic(), sim._ticks, sim.lagged_ticks
    time.sleep(2.0)
    elapsed = time.monotonic() - start
    simulated = (sim._ticks - ticks_before) - (sim.lagged_ticks - lag_before)
    rates = {topic: probe.rate(topic, start) for topic in
             ("tactile", "hand/state", "sim/truth", "camera/image_raw", "camera/camera_info")}
    # The node runs the configured number of physics ticks per wall second (it catches up late ticks).
    assert simulated / elapsed == pytest.approx(rate, rel=0.25), (simulated, elapsed)
    # What a subscriber in this (shared, loaded 2-core) process receives is of the right order.
    for topic in ("tactile", "hand/state", "sim/truth"):
        assert 0.4 * rate < rates[topic] < 1.3 * rate, rates
    # The camera renders in its own process and drops the frames it is late for, so under saturated
    # cores it gives way to the physics (measured with the render in a thread, two busy-loop
    # processes: tactile 89-102 Hz, camera 4-5 Hz; before that, both fell to 17 Hz together): a floor
    # of 3 Hz here.
    for topic in ("camera/image_raw", "camera/camera_info"):
        assert 0.1 * 30.0 < rates[topic] < 1.3 * 30.0, rates
    image = probe.last["camera/image_raw"]
    assert (image.encoding, image.width, image.height, image.step) == ("bgr8", 640, 480, 640 * 3)
    assert len(image.data) == 640 * 480 * 3
    info = probe.last["camera/camera_info"]
    assert info.width == 640 and len(info.k) == 9 and info.distortion_model == "plumb_bob"
    assert probe.last["sim/truth"].object_name == "cup"
    # physics follows the tick count, not the wall clock: exactly 1/rate per tick
    assert sim.model.time == pytest.approx(round(sim.model.time * rate) / rate, abs=1e-9)


def test_grasp_bounds_are_latched_and_commands_move_the_fingers(ros_context, wait):
    sim = make_sim(ros_context, camera_rate_hz=0.0)
    time.sleep(0.3)                                    # the probe subscribes late: transient local
    probe = Probe(ros_context, camera=False)
    assert wait(lambda: probe.count("hand/grasp_bounds") >= 1, 5.0)
    bounds = probe.last["hand/grasp_bounds"]
    lower, upper = sim.model.grasp_bounds
    np.testing.assert_allclose(bounds.lower, lower)
    np.testing.assert_allclose(bounds.upper, upper)
    target = lower + np.array([0.42, 0.22, 0.22])     # unequal, firm enough: turns to ~70 deg and holds
    assert wait(lambda: probe.count("sim/truth") > 0, 5.0)
    probe.command(target)
    assert wait(lambda: np.allclose(probe.last["hand/state"].commanded_stroke, target), 5.0)
    assert wait(lambda: probe.last["sim/truth"].yaw > 1.1, 10.0)
    time.sleep(0.5)
    truth = probe.last["sim/truth"]
    assert not truth.dropped and truth.slip_displacement < 1e-3
    tactile = probe.last["tactile"]
    assert all(tactile.valid) and min(tactile.force) > 0.0


def test_bad_commands_are_clipped_or_ignored(ros_context, wait):
    sim = make_sim(ros_context, camera_rate_hz=0.0)
    probe = Probe(ros_context, camera=False)
    assert wait(lambda: probe.count("hand/state") > 0, 5.0)
    before = np.array(probe.last["hand/state"].commanded_stroke)
    probe.command([float("nan"), 0.5, 0.5])
    probe.command([1.7, -0.2, 0.6])
    assert wait(lambda: np.allclose(probe.last["hand/state"].commanded_stroke, [1.0, 0.0, 0.6]), 5.0)
    assert not np.allclose(before, [1.0, 0.0, 0.6])
    assert np.all(np.isfinite(sim.model.command))


def test_reset_refused_after_a_drop_unless_the_operator_confirms(ros_context, wait):
    sim = make_sim(ros_context, camera_rate_hz=0.0)
    probe = Probe(ros_context, camera=False)
    assert wait(lambda: probe.count("sim/truth") > 0, 5.0)
    before = probe.call_reset(wait, operator_confirmed=False)       # no drop yet: plain reset works
    assert before.success
    probe.command([0.0, 0.0, 0.0])                                   # open the hand: it falls
    assert wait(lambda: probe.last["sim/truth"].dropped, 5.0)
    refused = probe.call_reset(wait, operator_confirmed=False)
    assert not refused.success and "operator_confirmed" in refused.message
    time.sleep(0.1)
    assert probe.last["sim/truth"].dropped                            # still dropped: sticky
    accepted = probe.call_reset(wait, operator_confirmed=True)
    assert accepted.success
    np.testing.assert_allclose(accepted.grasp_stroke, sim.model.hold_stroke)
    assert wait(lambda: not probe.last["sim/truth"].dropped, 5.0)
    truth = probe.last["sim/truth"]
    assert truth.slip_displacement < 1e-3 and abs(truth.yaw) < 1e-6


@pytest.mark.parametrize("name, value, message", [
    ("object", "glass", "choose one of"),
    ("tactile_rate_hz", 50.0, "tactile_rate_hz"),
    ("camera_rate_hz", 100.0, "camera_rate_hz"),
])
def test_bad_parameters_fail_at_start_naming_the_value(ros_context, name, value, message):
    with pytest.raises(Exception, match=message):
        SimHandNode(context=ros_context.context, parameter_overrides=[Parameter(name, value=value)])


@pytest.mark.parametrize("first_late_ms", [3, 7])
def test_a_tick_runs_in_the_callback_it_falls_due_in_not_one_period_later(ros_context, first_late_ms):
    # The timer's first callback came 3 ms late (start-up) and the later ones on time: before, the
    # origin sat 3 ms after the timer's grid, each punctual callback found its tick not yet due, and
    # the tick ran one callback later, stamped 10 ms before it was published (stamp -> hand/command
    # 11.4 ms median in bench_hand_loop_load). Driven with a fake clock: the stamp is the callback's.
    node = ros_context.add(SimHandNode(context=ros_context.context, parameter_overrides=[
        Parameter("camera_rate_hz", value=0.0), Parameter("randomise", value=False)]))
    period_ns = node._period_ns
    stamps = []
    node._tick = lambda stamp: stamps.append(stamp.sec * 10**9 + stamp.nanosec)
    fake = {"ns": 10**12 + first_late_ms * 1_000_000}       # first callback: grid + 3 or 7 ms

    class Clock:
        def now(self):
            return rclpy.time.Time(nanoseconds=fake["ns"])
    node.get_clock = lambda: Clock()
    node._on_tick()
    for k in range(1, 50):
        fake["ns"] = 10**12 + k * period_ns + (k % 3) * 200_000   # punctual, 0-0.4 ms of jitter
        n = len(stamps)
        node._on_tick()
        assert len(stamps) == n + 1, f"callback {k} ran {len(stamps) - n} ticks"
        assert 0 <= fake["ns"] - stamps[-1] <= 400_000 + 1, (k, fake["ns"] - stamps[-1])
    # the origin moved back by the first callback's lateness only, then stayed: real time kept
    assert np.all(np.diff(stamps)[3:] == period_ns)       # moved at callbacks 1 and 3 (by the jitter's 0.2 ms)
    assert stamps[-1] == 10**12 + 49 * period_ns
    # a callback two periods late runs the two ticks that fell due, the last stamped at its time
    fake["ns"] += 2 * period_ns
    n = len(stamps)
    node._on_tick()
    assert len(stamps) == n + 2 and stamps[-1] == 10**12 + 51 * period_ns


def _law_by_hand(force, u_policy, lower, upper, gain=2.0, scale=5.0, alpha_des=0.25):
    """Eqs. (6)-(9) of Falco et al. written out again (the oracle shares no code with slip_law)."""
    alpha = np.exp(-np.sum((np.asarray(force) / scale) ** 2))
    return np.clip(np.asarray(u_policy) + gain * (alpha - alpha_des), lower, upper)


def test_reflex_in_process_runs_the_law_in_the_tick_and_publishes_its_topics(ros_context, wait):
    from tic_msgs.msg import PolicyCommand, ReactiveState
    sim = make_sim(ros_context, camera_rate_hz=0.0, reflex_in_process=True, policy_timeout=5.0)
    probe = Probe(ros_context, camera=False)
    states, commands = {}, {}

    def keep(store):
        def cb(msg):
            with probe.lock:
                store[(msg.header.stamp.sec, msg.header.stamp.nanosec)] = msg
        return cb
    probe.node.create_subscription(ReactiveState, "reactive/state", keep(states), RELIABLE_10)
    probe.node.create_subscription(HandCommand, "hand/command", keep(commands), RELIABLE_10)
    tactile, hand = {}, {}
    probe.node.create_subscription(Tactile, "tactile", keep(tactile), RELIABLE_10)
    probe.node.create_subscription(HandState, "hand/state", keep(hand), RELIABLE_10)
    policy_pub = probe.node.create_publisher(PolicyCommand, "policy/command", RELIABLE_10)
    lower, upper = sim.model.grasp_bounds
    u_p = lower + 0.05                                  # a weak grip: the reflex closes the fingers
    assert wait(lambda: (policy_pub.publish(PolicyCommand(stroke=u_p.tolist())) or
                         sum(1 for m in list(states.values()) if m.status == 0) > 30), 10.0)
    # nothing subscribes hand/command in this mode: the law is the only command source
    assert probe.node.count_subscribers("hand/command") == 1          # the probe itself
    with probe.lock:
        ok = [(k, m) for k, m in states.items() if m.status == 0 and k in tactile and k in commands]
    assert len(ok) > 20
    for key, state in ok:
        expected = _law_by_hand(tactile[key].force, u_p, lower, upper)
        np.testing.assert_allclose(state.u, expected, atol=1e-12)
        np.testing.assert_allclose(commands[key].stroke, expected, atol=1e-12)
    # the command drives the physics from the next tick on: hand/state of tick k+1 reports the
    # command the law computed from tick k's sample
    with probe.lock:
        hand_states = dict(hand)
    period_ns = sim._period_ns
    followed = 0
    for (sec, nsec), state in ok:
        t = sec * 10**9 + nsec + period_ns
        nxt = hand_states.get((t // 10**9, t % 10**9))
        if nxt is not None:
            np.testing.assert_allclose(nxt.commanded_stroke, state.u, atol=1e-12)
            followed += 1
    assert followed > 10


def _children(pid: int) -> list[int]:
    """Process ids whose parent is pid (from /proc)."""
    out = []
    for entry in os.listdir("/proc"):
        if entry.isdigit():
            try:
                fields = open(f"/proc/{entry}/stat").read().rsplit(")", 1)[1].split()
            except OSError:
                continue
            if int(fields[1]) == pid:
                out.append(int(entry))
    return out


def test_the_camera_publishes_from_its_own_process_with_exposure_stamps_and_the_nodes_remappings(
        ros_context, wait):
    # remapped as a user would: the camera process publishes to the name sim_hand resolved
    sim = ros_context.add(SimHandNode(
        context=ros_context.context, cli_args=["--ros-args", "-r", "camera/image_raw:=cam/raw"],
        parameter_overrides=[Parameter("randomise", value=False), Parameter("seed", value=1),
                             Parameter("camera_rate_hz", value=20.0), Parameter("tactile_rate_hz", value=100.0)]))
    node = ros_context.add(rclpy.create_node("stamp_probe", context=ros_context.context))
    lock, tick_stamps, image_stamps = threading.Lock(), set(), []

    def on_tactile(msg):
        with lock:
            tick_stamps.add((msg.header.stamp.sec, msg.header.stamp.nanosec))

    def on_image(msg):
        with lock:
            image_stamps.append((msg.header.stamp.sec, msg.header.stamp.nanosec))

    deep = QoSProfile(reliability=ReliabilityPolicy.RELIABLE, history=HistoryPolicy.KEEP_LAST, depth=200)
    node.create_subscription(Tactile, "tactile", on_tactile, deep)
    node.create_subscription(Image, "cam/raw", on_image, qos_profile_sensor_data)
    assert wait(lambda: len(image_stamps) > 8, 60.0), "no images on the remapped topic"

    def covered():
        """The frames (but the first two: they may come before the first tick) whose time the received
        ticks span; the executor of this loaded process takes the tactile samples seconds behind.
        Called with the lock held."""
        if not tick_stamps:
            return []
        first, last = min(tick_stamps), max(tick_stamps)
        return [stamp for stamp in image_stamps[2:] if first <= stamp <= last]

    def enough():
        with lock:
            return len(covered()) >= 5
    assert wait(enough, 30.0), (len(tick_stamps), len(image_stamps))
    with lock:
        later = covered()
        ticks = sorted(sec * 10**9 + nanosec for sec, nanosec in tick_stamps)
    # A frame shows a tick's state and carries that tick's stamp (the exposure): on the 10 ms grid of
    # the ticks before it to the nanosecond, which a stamp of the frame's own time would never be. (The
    # grid of the nearest tick received before it, not the set of samples: this loaded executor takes
    # them seconds late and its queue drops some; the grid itself moves only in the first callbacks.)
    ns = [sec * 10**9 + nanosec for sec, nanosec in later]
    off_grid = [t for t in ns if (t - max(k for k in ticks if k <= t)) % 10_000_000 != 0]
    assert not off_grid, (len(off_grid), len(ns), off_grid[:3])
    camera = sim._camera
    assert camera.pid != os.getpid() and camera.pid in _children(os.getpid())
    names = [name for name, _ in node.get_node_names_and_namespaces()]
    assert "sim_hand_camera" in names
    sim.destroy_node()                                # closes the pipe: the camera process ends
    assert wait(lambda: camera.pid not in _children(os.getpid()), 5.0)


def test_the_camera_process_runs_at_normal_policy_and_ends_when_sim_hand_is_killed():
    """sim_hand as its own process asks SCHED_FIFO 50; its camera process must not keep that policy
    (it is started from a real-time thread) but runs at nice -20 when the priority was granted, and it
    must not outlive a sim_hand killed with SIGKILL (no clean-up code of sim_hand runs then)."""
    from tic_common import realtime

    sim = subprocess.Popen([sys.executable, "-m", "tic_hand_driver.sim_node", "--ros-args", "-p",
                            "realtime_priority:=50", "-p", "camera_rate_hz:=10.0"],
                           stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        deadline = time.monotonic() + 60.0
        while not _children(sim.pid) and time.monotonic() < deadline:
            time.sleep(0.1)
        children = _children(sim.pid)
        assert children, "sim_hand started no camera process within 60 s"
        time.sleep(1.0)                               # its threads (DDS) started
        parent, child = realtime.process_policies(sim.pid), realtime.process_policies(children[0])
        granted = all(policy == (os.SCHED_FIFO, 50) for policy in parent.values())
        assert child and all(policy[0] == os.SCHED_OTHER for policy in child.values()), child
        nices = {os.getpriority(os.PRIO_PROCESS, tid) for tid in child}
        assert nices == ({realtime.FAVOURED_NICE} if granted else {0}), (granted, nices)
        sim.kill()
        sim.wait(10)
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and any(os.path.exists(f"/proc/{pid}") for pid in children):
            time.sleep(0.1)
        assert not any(os.path.exists(f"/proc/{pid}") for pid in children), "the camera process outlived sim_hand"
    finally:
        if sim.poll() is None:
            sim.kill()
            sim.wait()
