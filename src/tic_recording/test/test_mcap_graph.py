"""Whole-graph tests: the `recorder` and `replay` executables as separate processes.

They are started the way `ros2 run` starts them (lib/tic_recording/<executable> from the ament
index), talk to this test process over DDS, and are stopped with SIGINT (clean exit, no
traceback, a complete file) or SIGKILL (a file readable up to its last chunk).
"""

import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

rclpy = pytest.importorskip("rclpy")
from rclpy.node import Node  # noqa: E402
from rclpy.serialization import serialize_message  # noqa: E402

from tic_msgs.msg import Tactile  # noqa: E402
from tic_recording.bag_reader import read_bag  # noqa: E402
from tic_recording.mcap_writer import END_METADATA_NAME, START_METADATA_NAME, BagWriter, TopicSpec  # noqa: E402

pytestmark = pytest.mark.graph

WARMUP_S = 3.0   # [s] published (as -1) before the counted messages, while discovery completes


def assert_all_counted(bag, count):
    """The file holds every counted message, in order, after warm-up messages only; if it does not
    start at the publisher's first message, its metadata says the start is not proven complete.
    A failure shows the recorder's own accounting (received, lost before the recorder, dropped,
    tail unverified), which says where missing messages went."""
    values = bag["tactile"].array("force")[:, 0].tolist()
    counted = [v for v in values if v >= 0]
    accounting = {key: bag.metadata.get(END_METADATA_NAME, {}).get(key) for key in (
        "message_counts", "received_counts", "lost_before_recorder_counts", "dropped_counts",
        "decimated_counts", "tail_unverified", "head_unverified", "stopped_by")}
    missing = sorted(set(range(count)) - {int(v) for v in counted})
    assert values[-count:] == [float(i) for i in range(count)], (
        f"{len(missing)} counted messages missing (first {missing[:3]}, last {missing[-3:]}), "
        f"{len(values) - len(counted)} warm-up; recorder's accounting: {accounting}")
    assert set(values[:-count]) <= {-1.0}
    return values


def resolve_executable(package: str, executable: str):
    """<prefix>/lib/<package>/<executable> from the ament index, as ros2run finds it."""
    from ament_index_python.packages import get_package_prefix

    return Path(get_package_prefix(package)) / "lib" / package / executable


def start_recorder(tmp_path, experiment, *extra):
    command = [str(resolve_executable("tic_recording", "recorder")), "--ros-args",
               "-p", f"out_dir:={tmp_path}", "-p", f"experiment:={experiment}", "-p", "trial:=1",
               "-p", "rollout:=2", "-p", "topics:=[tactile]", *extra]
    return subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)


def publish_tactile(ros_context, wait, count, process, burst=False):
    """WARMUP_S of warm-up messages (-1) at 200 Hz, then count messages 0, 1, ... at 200 Hz, or with
    burst as fast as they can be published (from a publisher whose history holds them all, so that
    none is lost before the recorder: they wait in the recorder's subscription until it takes them)."""
    node = ros_context.add(Node("graph_publisher", context=ros_context.context))
    publisher = node.create_publisher(Tactile, "tactile", count if burst else 10)
    assert wait(lambda: publisher.get_subscription_count() > 0 or process.poll() is not None, 20.0)
    assert process.poll() is None, process.communicate()
    # The publisher sees the match before the recorder has matched the publisher; samples sent in
    # that window are dropped by DDS (volatile durability). A recorder is up long before a rollout
    # in use; here discovery gets WARMUP_S of messages marked -1 first (a fixed 1 s pause was not
    # enough once in CI: the recorder matched 1.6 s late and its file began at message 128).
    for _ in range(int(WARMUP_S * 200)):
        msg = Tactile()
        msg.force = [-1.0, 0.0, 0.0]
        publisher.publish(msg)
        time.sleep(1 / 200)
    for i in range(count):
        msg = Tactile()
        msg.force = [float(i), 0.0, 0.0]
        publisher.publish(msg)
        if not burst:
            time.sleep(1 / 200)  # the tactile rate


def wait_until_written(path, last_value, timeout):
    """Until the recorder's file on disk holds the message whose force[0] is last_value (chunks are
    written at least every max_chunk_age, 1 s), or timeout. True if it does."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if path.is_file():
            try:
                values = read_bag(path)["tactile"].array("force")[:, 0]
                if values.size and values[-1] == last_value:
                    return True
            except (KeyError, ValueError, OSError):
                pass                                  # no complete chunk yet
        time.sleep(0.5)
    return False


def stop(process, sig):
    process.send_signal(sig)
    try:
        return process.communicate(timeout=15)
    except subprocess.TimeoutExpired:
        process.kill()
        raise


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_recorder_process_sigint_closes_a_complete_file(ros_context, wait, tmp_path, signum):
    # SIGTERM too: what timeout, CI and service managers send.
    name = signal.Signals(signum).name.lower()
    process = start_recorder(tmp_path, name)
    try:
        publish_tactile(ros_context, wait, 150, process)
        # Signal once the recorder has taken and written the last message: a sample lost in its first
        # transmission is resent only after the writer's next heartbeat (Fast DDS: every 3 s), and
        # under CI load the recorder's executor fell seconds behind a 200 Hz stream (2026-12-18: 332
        # warm-up messages taken when a fixed 4 s wait ended; on SIGINT rclpy's context is shut down
        # and what DDS still queues is not taken). What this test checks is that the signal closes a
        # complete file holding everything received, so it waits for "received" (bounded).
        written = wait_until_written(tmp_path / f"{name}_trial01_rollout02.mcap", 149.0, 30.0)
    finally:
        out, err = stop(process, signum)
    assert process.returncode == 0, err
    assert "Traceback" not in err + out
    assert written, "the recorder had not written the last of the 150 messages within 30 s"
    bag = read_bag(tmp_path / f"{name}_trial01_rollout02.mcap")
    assert bag.complete
    assert set(bag.counts) == {"/tactile"}
    values = assert_all_counted(bag, 150)
    if len(values) < 150 + int(WARMUP_S * 200):      # the recorder matched after the first warm-up message
        assert bag.metadata[END_METADATA_NAME]["head_unverified"] == ["/tactile"]
    assert bag.metadata[START_METADATA_NAME]["experiment"] == name


@pytest.fixture
def saturated_cores():
    """Two busy processes beside the test (this machine has 2 cores): the recorder falls behind. Each
    stops by itself after 120 s, should this process be killed before it can stop them."""
    burn = "import time\nend = time.monotonic() + 120\nwhile time.monotonic() < end: pass"
    burners = [subprocess.Popen([sys.executable, "-c", burn]) for _ in range(2)]
    try:
        yield
    finally:
        for burner in burners:
            burner.kill()
            burner.wait()


@pytest.mark.parametrize("signum", [signal.SIGINT, signal.SIGTERM])
def test_recorder_process_signalled_at_once_drains_what_it_had_not_taken(ros_context, wait, tmp_path, signum,
                                                                          saturated_cores):
    # The signal comes as soon as the last message is published, with both cores busy and the counted
    # messages sent in one burst: whatever DDS still holds for the recorder's subscription is taken
    # and written before the file is closed (its context outlives the signal). Before, rclpy's
    # handler shut the context down at once and the tail the recorder had not taken was lost (at
    # 98334d7: 1 of 4 runs lost the last message at 200 Hz; with the burst, 4 of 4 lost 294-299 of 300).
    name = f"drain_{signal.Signals(signum).name.lower()}"
    process = start_recorder(tmp_path, name)
    try:
        publish_tactile(ros_context, wait, 300, process, burst=True)
    finally:
        out, err = stop(process, signum)
    assert process.returncode == 0, err
    assert "Traceback" not in err + out
    bag = read_bag(tmp_path / f"{name}_trial01_rollout02.mcap")
    assert bag.complete
    assert bag.metadata[END_METADATA_NAME]["stopped_by"] == "signal"
    assert_all_counted(bag, 300)


def test_recorder_process_sigkill_leaves_everything_before_the_last_chunk(ros_context, wait, tmp_path):
    # A 0.2 s chunk age: a chunk is written by the writer thread even when the topic falls silent;
    # what a kill can lose is the reorder window (0.1 s here) plus the chunk age.
    process = start_recorder(tmp_path, "sigkill", "-p", "max_chunk_age:=0.2", "-p", "reorder_window:=0.1")
    try:
        publish_tactile(ros_context, wait, 150, process)
        # > reorder_window + max_chunk_age (the last messages are in a written chunk) and > the 3 s
        # heartbeat period after which DDS resends a sample lost in its first transmission
        time.sleep(4.0)
    finally:
        stop(process, signal.SIGKILL)
    assert process.returncode == -signal.SIGKILL
    bag = read_bag(tmp_path / "sigkill_trial01_rollout02.mcap")
    assert not bag.complete and bag.problem
    assert set(bag.counts) == {"/tactile"}
    assert_all_counted(bag, 150)


def test_replay_process_plays_a_bag_and_exits(ros_context, wait, tmp_path):
    bag = tmp_path / "to_play.mcap"
    writer = BagWriter(bag, {"/tactile": TopicSpec("tic_msgs/msg/Tactile")})
    for i in range(40):
        msg = Tactile()
        msg.force = [float(i), 0.0, 0.0]
        writer.write("/tactile", serialize_message(msg), 10**18 + i * 10_000_000)
    writer.close()
    node = ros_context.add(Node("graph_listener", context=ros_context.context))
    received = []
    node.create_subscription(Tactile, "replayed/tactile", lambda m: received.append(m.force[0]), 50)
    command = [str(resolve_executable("tic_recording", "replay")), "--ros-args", "-p", f"bag:={bag}",
               "-p", "remap:=['tactile:=replayed/tactile']", "-p", "wait_for_subscribers:=10.0"]
    process = subprocess.Popen(command, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        out, err = process.communicate(timeout=30)
    finally:
        if process.poll() is None:
            process.kill()
    assert process.returncode == 0, err
    assert "replay finished: 40 messages published" in err + out
    assert wait(lambda: len(received) == 40, 5.0), received
    assert received == [float(i) for i in range(40)]
