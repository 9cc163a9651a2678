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
from tic_recording.mcap_writer import BagWriter, TopicSpec, _metadata_strings, yaml_value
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


def test_writer_thread_writes_in_receive_order_within_the_window(tmp_path):
    now = [0]  # nothing is due until the clock moves past every receive time + window
    writer = BagWriter(tmp_path / "order.mcap", TOPICS, chunk_size=4096)
    pipeline = BackgroundWriter(writer, memory_budget=10_000_000, reorder_window=1.0, clock_ns=lambda: now[0])
    rng = np.random.default_rng(1)
    # Receive times 0..2 s, delivered to the pipeline in a shuffled order within 0.5 s: the file
    # must hold them sorted.
    receive = np.sort(rng.integers(0, 2_000_000_000, size=300)) + 1_000_000_000
    order = np.argsort(receive + rng.integers(0, 500_000_000, size=receive.size))
    for i in order:
        pipeline.submit("/tactile" if i % 2 else "/hand/state", bytes([i % 256]) * 30 if i % 2 else b"\0" * 40,
                        int(receive[i]), int(receive[i]))
    now[0] = 20_000_000_000
    pipeline.finish(timeout=10)
    writer.close({"n": 300})
    assert check_mcap(writer.path) == []
    bag = read_bag(writer.path)
    logs = np.sort(np.concatenate([bag["/tactile"].log_time_ns, bag["/hand/state"].log_time_ns]))
    assert np.array_equal(logs, np.sort(receive))
    assert pipeline.adjusted == {} and pipeline.dropped == {}


def test_late_message_is_clamped_and_counted_not_written_backwards(tmp_path):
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
