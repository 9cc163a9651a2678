"""The recorder's writer thread and loss accounting (plain pytest, no rclpy), and the strict MCAP
checker the other tests use (it must catch what the old recorder wrote: log times out of order).
"""


import numpy as np
import pytest
import yaml
from mcap.writer import CompressionType, Writer

from tic_recording import mcap_check
from tic_recording.bag_reader import read_bag
from tic_recording.mcap_check import check_mcap
from tic_recording.mcap_writer import BagWriter, Compression, TopicSpec, _metadata_strings, yaml_value
from tic_recording.write_pipeline import BackgroundWriter, SequenceTracker

TOPICS = {"/tactile": TopicSpec("tic_msgs/msg/Tactile"), "/hand/state": TopicSpec("tic_msgs/msg/HandState")}


def test_sequence_tracker_counts_exactly_the_missing_numbers():
    # Oracle: the set difference between what a publisher numbered and what arrived.
    rng = np.random.default_rng(4)
    for _ in range(20):
        published = np.arange(1, 400)
        delivered = np.sort(rng.choice(published, size=rng.integers(1, 399), replace=False))
        tracker = SequenceTracker()
        lost = sum(tracker.observe("/t", int(s))[0] for s in delivered)
        assert lost == len(set(range(int(delivered[0]), int(delivered[-1]) + 1)) - set(delivered.tolist()))
    tracker = SequenceTracker()
    tracker.observe("/t", 10)
    assert tracker.observe("/t", 3) == (0, True)  # a restarted (or second) publisher: no gap invented
    assert tracker.observe("/t", None) == (0, False)


def test_writer_thread_writes_in_receive_order_across_lagging_topics(tmp_path):
    # Each topic arrives in its own receive order, but /hand/state is delivered 0.4 s later than
    # /tactile (an executor taking one queue late): the file must hold both merged in receive order,
    # without waiting for the window and without adjusting any log time.
    now = [0.0]
    writer = BagWriter(tmp_path / "order.mcap", TOPICS, chunk_size=4096)
    pipeline = BackgroundWriter(writer, memory_budget=10_000_000, reorder_window=1.0, clock=lambda: now[0])
    rng = np.random.default_rng(1)
    receive = {"/tactile": np.sort(rng.integers(0, 2_000_000_000, 200)) + 10**9,
               "/hand/state": np.sort(rng.integers(0, 2_000_000_000, 200)) + 10**9}
    lag = {"/tactile": 0, "/hand/state": 400_000_000}
    deliveries = sorted((int(t) + lag[topic], topic, int(t)) for topic, times in receive.items() for t in times)
    for delivered_at, topic, t in deliveries:
        now[0] = delivered_at * 1e-9  # the clock advances with the deliveries, never past the window
        pipeline.submit(topic, bytes([t % 256]) * 30, t, t)
    pipeline.finish(timeout=10)
    writer.close({"n": 400})
    assert check_mcap(writer.path) == []
    bag = read_bag(writer.path)
    logs = np.concatenate([bag["/tactile"].log_time_ns, bag["/hand/state"].log_time_ns])
    assert np.array_equal(np.sort(logs), np.sort(np.concatenate(list(receive.values()))))
    assert pipeline.adjusted == {} and pipeline.dropped == {}


def test_a_message_waits_for_the_slower_topic_then_at_most_the_window(tmp_path):
    import time

    now = [100.0]
    writer = BagWriter(tmp_path / "wait.mcap", TOPICS)
    pipeline = BackgroundWriter(writer, memory_budget=10_000_000, reorder_window=1.0, clock=lambda: now[0])
    pipeline.submit("/hand/state", b"\0" * 10, 1_000, 1_000)
    pipeline.submit("/tactile", b"\1" * 10, 2_000, 2_000)  # /hand/state has not passed 2000 yet

    def written():
        time.sleep(0.1)  # a few writer-thread ticks
        return dict(writer.counts)

    assert written() == {"/tactile": 0, "/hand/state": 1}
    pipeline.delivered("/hand/state", 3_000)  # e.g. a decimated message: the watermark moves on
    assert written() == {"/tactile": 1, "/hand/state": 1}
    pipeline.submit("/tactile", b"\1" * 10, 5_000, 5_000)
    assert written()["/tactile"] == 1  # held: /hand/state is streaming and behind
    now[0] += 1.5  # past the window: written anyway
    assert written()["/tactile"] == 2
    pipeline.finish(timeout=10)
    writer.close()


def test_late_message_is_clamped_and_counted_not_written_backwards(tmp_path):
    # A window of 0: nothing waits, so a message delivered after a later one must be clamped.
    writer = BagWriter(tmp_path / "late.mcap", TOPICS)
    pipeline = BackgroundWriter(writer, memory_budget=10_000_000, reorder_window=0.0)
    base = 1_700_000_000_000_000_000
    pipeline.submit("/hand/state", b"\0" * 40, base + 2_000_000_000, base)
    import time

    deadline = time.monotonic() + 5
    while writer.counts["/hand/state"] == 0 and time.monotonic() < deadline:
        time.sleep(0.01)
    pipeline.submit("/tactile", b"\1" * 30, base + 500_000_000, base)  # 1.5 s older than the frontier
    pipeline.finish(timeout=10)
    writer.close()
    assert check_mcap(writer.path) == []
    assert pipeline.adjusted == {"/tactile": 1}
    assert pipeline.max_adjustment_ns == 1_500_000_000


def test_memory_budget_drops_are_counted_exactly(tmp_path):
    writer = BagWriter(tmp_path / "budget.mcap", TOPICS)
    # A window longer than the test: nothing is written until finish(), so the queue fills.
    pipeline = BackgroundWriter(writer, memory_budget=1000, reorder_window=10.0)
    accepted = [pipeline.submit("/hand/state", b"\0" * 100, 1_000 + k, 1_000 + k) for k in range(25)]
    assert accepted == [True] * 10 + [False] * 15
    assert pipeline.dropped == {"/hand/state": 15} and pipeline.peak_bytes == 1000
    pipeline.finish(timeout=10)
    writer.close()
    assert read_bag(writer.path).counts["/hand/state"] == 10


def test_checker_catches_log_time_out_of_order_and_a_bad_statistics_count(tmp_path):
    path = tmp_path / "backwards.mcap"
    with open(path, "wb") as stream:
        writer = Writer(stream, chunk_size=200, compression=CompressionType.ZSTD)
        writer.start("ros2", "test")
        schema = writer.register_schema("x/msg/Y", "ros2msg", b"uint8 a\n")
        channel = writer.register_channel("/a", "cdr", schema)
        for k, t in enumerate([5, 6, 7, 3, 8, 9, 1, 10] * 5):  # what the old recorder wrote
            writer.add_message(channel, log_time=t, data=b"\0\1\0\0\7", publish_time=t, sequence=k)
        writer.finish()
    problems = check_mcap(path)
    assert any("log time goes back" in p for p in problems), problems
    assert any("overlap" in p for p in problems), problems
    # Change the Statistics' message count by one: the checker must see it.
    data = bytearray(path.read_bytes())
    start = len(mcap_check.MAGIC)
    offset = next(o for o, op, _ in mcap_check._records(data, start, len(data) - start) if op == mcap_check.STATISTICS)
    data[offset + 9] ^= 0x01
    bad = tmp_path / "bad_stats.mcap"
    bad.write_bytes(bytes(data))
    assert any("Statistics.message_count" in p for p in check_mcap(bad))


@pytest.mark.parametrize("value", [1, 0.1, 1e300, True, None, "text", [1.0, 2.5], {"a": {"b": [1, "x"]}}, -7])
def test_metadata_values_are_clean_yaml_that_reads_back(value):
    text = yaml_value(value)
    assert "..." not in text and "\n" not in text
    assert yaml.safe_load(text) == value
    assert _metadata_strings({"k": value})["k"] == (value if isinstance(value, str) else text)


@pytest.mark.parametrize("compression", list(Compression))
def test_files_written_through_the_pipeline_pass_the_strict_checker(tmp_path, compression):
    writer = BagWriter(tmp_path / f"{compression.value}.mcap", TOPICS, chunk_size=2048, compression=compression)
    writer.add_metadata("tic_rollout", {"trial": 1})
    pipeline = BackgroundWriter(writer, memory_budget=10_000_000, reorder_window=0.0)
    rng = np.random.default_rng(7)
    for k in range(500):
        topic = "/tactile" if k % 3 else "/hand/state"
        pipeline.submit(topic, rng.bytes(int(rng.integers(20, 400))), 10**9 + 10**6 * k, 10**9 + 10**6 * k)
    pipeline.finish(timeout=10)
    writer.close({"outcome": "IN_GOAL"})
    assert check_mcap(writer.path) == []
    counts = read_bag(writer.path).counts
    assert counts == {"/tactile": 333, "/hand/state": 167}
