"""BagWriter against independent readers (plain pytest, no rclpy).

Messages are serialized with the `rosbags` typestore (an implementation independent of both the
middleware and mcap_ros2), written with BagWriter, then read back with mcap's own summary reader,
rosbags' AnyReader, mcap_ros2's decoder and our bag_reader.
"""

import errno
import io
import os
import re
import signal
import subprocess
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader
from rosbags.highlevel import AnyReader
from rosbags.typesys import Stores, get_types_from_msg, get_typestore

from tic_recording.bag_reader import read_bag
from tic_recording.mcap_writer import (
    DEFINITION_SEPARATOR,
    END_METADATA_NAME,
    START_METADATA_NAME,
    BagWriter,
    Compression,
    Durability,
    MessageDefinitionNotFound,
    QosSpec,
    RecordingError,
    RecordingStorageError,
    Reliability,
    TopicSpec,
    find_definition_file,
    message_definition,
    prepare_output_dir,
    qos_profiles_from_yaml,
    qos_profiles_to_yaml,
    rollout_file_name,
)

TACTILE = "tic_msgs/msg/Tactile"
IMAGE = "sensor_msgs/msg/Image"
SECOND = 1_000_000_000


@pytest.fixture(scope="module")
def typestore():
    store = get_typestore(Stores.ROS2_JAZZY)
    # tic_msgs from its installed .msg text, parsed by rosbags (not by our resolver).
    for name in ("Tactile", "ReactiveState", "ObjectState"):
        text = find_definition_file(f"tic_msgs/msg/{name}").read_text()
        store.register(get_types_from_msg(text, f"tic_msgs/msg/{name}"))
    return store


def tactile_cdr(store, i):
    cls = store.types[TACTILE]
    header = store.types["std_msgs/msg/Header"](
        stamp=store.types["builtin_interfaces/msg/Time"](sec=i, nanosec=500), frame_id="hand"
    )
    msg = cls(header=header, force=np.array([0.1 * i, 1.0, 2.0]), raw=np.array([i, 2, 3], np.uint16),
              valid=np.array([True, False, True]))
    return store.serialize_cdr(msg, TACTILE)


def image_cdr(store, i, height=6, width=8):
    cls = store.types[IMAGE]
    header = store.types["std_msgs/msg/Header"](stamp=store.types["builtin_interfaces/msg/Time"](sec=i, nanosec=0),
                                               frame_id="camera")
    pixels = (np.arange(height * width * 3) + i).astype(np.uint8)
    msg = cls(header=header, height=height, width=width, encoding="rgb8", is_bigendian=0, step=width * 3,
              data=pixels)
    return store.serialize_cdr(msg, IMAGE)


def write_sample(path, store, n_tactile=50, n_image=5, compression=Compression.ZSTD, chunk_size=2048):
    topics = {
        "/tactile": TopicSpec(TACTILE),
        "/camera/image_raw": TopicSpec(IMAGE, (QosSpec(reliability=Reliability.BEST_EFFORT, depth=5),)),
        "/reactive/state": TopicSpec("tic_msgs/msg/ReactiveState"),  # never published: 0 messages
    }
    writer = BagWriter(path, topics, chunk_size=chunk_size, compression=compression)
    writer.add_metadata(START_METADATA_NAME, {"experiment": "unit", "configuration": {"dt": 0.1, "K": [1, 2, 3]}})
    for i in range(n_tactile):
        writer.write("/tactile", tactile_cdr(store, i), SECOND + i * 10_000_000, SECOND + i * 10_000_000 - 1000)
        if i % (n_tactile // n_image) == 0:
            writer.write("/camera/image_raw", image_cdr(store, i), SECOND + i * 10_000_000 + 1)
    writer.close({"outcome": "IN_GOAL", "final_yaw": 0.5})
    return writer


# --- message definitions ------------------------------------------------------------------------

def split_sections(text):
    """Independent parse of the concatenated definition: root text, then {type: text}."""
    parts = text.split(DEFINITION_SEPARATOR + "\n")
    sections = {}
    for part in parts[1:]:
        first, _, body = part.partition("\n")
        assert first.startswith("MSG: "), first
        sections[first[5:]] = body
    return parts[0], sections


def test_definition_holds_every_dependency_once_with_its_own_text():
    text = message_definition("sensor_msgs/msg/Image")
    root, sections = split_sections(text)
    assert root.strip() == find_definition_file("sensor_msgs/msg/Image").read_text().strip()
    assert sorted(sections) == ["builtin_interfaces/Time", "std_msgs/Header"]
    for name, body in sections.items():
        package, type_name = name.split("/")
        assert body.strip() == find_definition_file(f"{package}/msg/{type_name}").read_text().strip()


def test_definition_follows_nested_and_same_package_dependencies():
    # PoseStamped -> Header -> Time, Pose -> Point, Quaternion: two levels, shared leaves once.
    _, sections = split_sections(message_definition("geometry_msgs/PoseStamped"))
    assert set(sections) == {"std_msgs/Header", "builtin_interfaces/Time", "geometry_msgs/Pose",
                             "geometry_msgs/Point", "geometry_msgs/Quaternion"}


def test_definition_of_unknown_type_says_what_to_do():
    with pytest.raises(MessageDefinitionNotFound, match="source"):
        message_definition("tic_msgs/msg/DoesNotExist")
    with pytest.raises(ValueError, match="package/msg/Name"):
        message_definition("Tactile")


def test_definition_is_parsed_by_rosbags_into_the_same_fields(typestore):
    # rosbags reads the concatenated text (as it does from any rosbag2 mcap) ...
    from rosbags.typesys.msg import get_types_from_msg as parse
    types = parse(message_definition(TACTILE), TACTILE)
    assert TACTILE in types and "std_msgs/msg/Header" in types
    # ... and finds the same fields as the registered Tactile type.
    assert [f[0] for f in types[TACTILE][1]] == list(typestore.fielddefs[TACTILE][1][i][0] for i in range(4))


# --- QoS ----------------------------------------------------------------------------------------

def test_qos_yaml_uses_rosbag2_version9_strings_and_round_trips():
    specs = [QosSpec(), QosSpec(reliability=Reliability.BEST_EFFORT, durability=Durability.TRANSIENT_LOCAL,
                                depth=1, deadline=(1, 500))]
    text = qos_profiles_to_yaml(specs)
    loaded = yaml.safe_load(text)
    assert loaded[1]["reliability"] == "best_effort" and loaded[1]["durability"] == "transient_local"
    assert loaded[1]["deadline"] == {"sec": 1, "nsec": 500}
    assert qos_profiles_from_yaml(text) == specs


def test_qos_from_old_integer_profiles():
    # rosbag2 before metadata version 9 wrote rmw enum integers (1 = reliable / keep_last, 2 = volatile).
    old = "- history: 1\n  depth: 5\n  reliability: 2\n  durability: 1\n"
    (spec,) = qos_profiles_from_yaml(old)
    assert spec.reliability is Reliability.BEST_EFFORT and spec.durability is Durability.TRANSIENT_LOCAL


# --- file layout and readers --------------------------------------------------------------------

@pytest.mark.parametrize("compression", [Compression.ZSTD, Compression.LZ4])
def test_layout_is_what_rosbag2_needs(tmp_path, typestore, compression):
    path = tmp_path / "layout.mcap"
    write_sample(path, typestore, compression=compression)
    with open(path, "rb") as handle:
        reader = make_reader(handle)
        header = reader.get_header()
        summary = reader.get_summary()
        metadata = {m.name: m.metadata for m in reader.iter_metadata()}
    assert header.profile == "ros2"
    assert {s.encoding for s in summary.schemas.values()} == {"ros2msg"}
    assert {s.name for s in summary.schemas.values()} == {TACTILE, IMAGE, "tic_msgs/msg/ReactiveState"}
    assert {c.message_encoding for c in summary.channels.values()} == {"cdr"}
    for channel in summary.channels.values():
        assert qos_profiles_from_yaml(channel.metadata["offered_qos_profiles"])
    by_topic = {c.topic: c.id for c in summary.channels.values()}
    stats = summary.statistics
    assert stats.message_count == 55
    assert stats.channel_message_counts[by_topic["/tactile"]] == 50
    assert stats.channel_message_counts[by_topic["/camera/image_raw"]] == 5
    assert stats.channel_message_counts.get(by_topic["/reactive/state"], 0) == 0
    assert stats.message_start_time == SECOND
    assert len(summary.chunk_indexes) > 1
    assert {ci.compression for ci in summary.chunk_indexes} == {compression.value}
    assert all(ci.message_index_length > 0 for ci in summary.chunk_indexes)
    assert all(ci.compressed_size < ci.uncompressed_size for ci in summary.chunk_indexes)
    assert yaml.safe_load(metadata[START_METADATA_NAME]["configuration"]) == {"dt": 0.1, "K": [1, 2, 3]}
    assert metadata[END_METADATA_NAME]["outcome"] == "IN_GOAL"


def test_rosbags_reads_every_message_with_its_qos(tmp_path, typestore):
    path = tmp_path / "rosbags.mcap"
    write_sample(path, typestore)
    with AnyReader([path]) as reader:
        counts = {c.topic: c.msgcount for c in reader.connections}
        forces = [reader.deserialize(raw, c.msgtype).force for c, _, raw in reader.messages()
                  if c.topic == "/tactile"]
        image_qos = next(c for c in reader.connections if c.topic == "/camera/image_raw").ext.offered_qos_profiles
    assert counts == {"/tactile": 50, "/camera/image_raw": 5, "/reactive/state": 0}
    np.testing.assert_allclose(np.array(forces)[:, 0], 0.1 * np.arange(50))
    assert image_qos[0].reliability.name == "BEST_EFFORT" and image_qos[0].depth == 5


def test_mcap_ros2_decoder_reads_every_message(tmp_path, typestore):
    from mcap_ros2.decoder import DecoderFactory

    path = tmp_path / "mcap_ros2.mcap"
    write_sample(path, typestore)
    seen = {}
    with open(path, "rb") as handle:
        reader = make_reader(handle, decoder_factories=[DecoderFactory()])
        for _, channel, _, decoded in reader.iter_decoded_messages():
            seen.setdefault(channel.topic, []).append(decoded)
    assert len(seen["/tactile"]) == 50 and len(seen["/camera/image_raw"]) == 5
    assert [m.raw[0] for m in seen["/tactile"]] == list(range(50))
    assert seen["/tactile"][7].header.stamp.sec == 7 and seen["/tactile"][7].header.frame_id == "hand"
    assert bytes(seen["/camera/image_raw"][1].data)[:3] == bytes([10, 11, 12])


def test_bag_reader_arrays_match_what_was_written(tmp_path, typestore):
    path = tmp_path / "arrays.mcap"
    write_sample(path, typestore)
    bag = read_bag(path)
    assert bag.complete and bag.profile == "ros2"
    assert bag.counts == {"/tactile": 50, "/camera/image_raw": 5, "/reactive/state": 0}
    tactile = bag["tactile"]
    np.testing.assert_allclose(tactile.array("force")[:, 0], 0.1 * np.arange(50))
    np.testing.assert_array_equal(tactile.array("raw")[:, 0], np.arange(50))
    np.testing.assert_allclose(tactile.stamp, np.arange(50) + 500e-9)
    np.testing.assert_allclose(tactile.time, 1.0 + 0.01 * np.arange(50))
    assert np.all(tactile.publish_time_ns == tactile.log_time_ns - 1000)
    images = bag["camera/image_raw"].images()
    assert images.shape == (5, 6, 8, 3) and images[1, 0, 0, 0] == 10
    assert bag.metadata[START_METADATA_NAME]["configuration"]["K"] == [1, 2, 3]
    assert bag.metadata[END_METADATA_NAME]["final_yaw"] == 0.5


# --- nothing lost -------------------------------------------------------------------------------

class FillingDisk(io.RawIOBase):
    """A file that accepts `capacity` bytes (really writing them) and then fails with ENOSPC."""

    def __init__(self, path, capacity):
        self._file = open(path, "wb", buffering=0)
        self.capacity = capacity

    def writable(self):
        return True

    def write(self, data):
        if self._file.tell() + len(data) > self.capacity:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return self._file.write(data)

    def close(self):
        self._file.close()
        super().close()


def test_full_disk_raises_a_clear_error_and_keeps_what_was_written(tmp_path, typestore):
    path = tmp_path / "full.mcap"
    writer = BagWriter(path, {"/tactile": TopicSpec(TACTILE)}, chunk_size=1024,
                       opener=lambda p: FillingDisk(p, 8000))
    written = 0
    with pytest.raises(RecordingStorageError) as raised:
        for i in range(10_000):
            writer.write("/tactile", tactile_cdr(typestore, i), SECOND + i)
            written += 1
    error = raised.value
    assert error.errno == errno.ENOSPC and error.path == path
    assert "No space left" in str(error) and "free disk space" in str(error)
    # The writer refuses to go on (no silent gap), with the same error.
    with pytest.raises(RecordingStorageError):
        writer.write("/tactile", tactile_cdr(typestore, 0), SECOND)
    with pytest.raises(RecordingStorageError):
        writer.close()
    # What reached the disk before the failure is readable: whole chunks, in order.
    bag = read_bag(path)
    raw = bag["/tactile"].array("raw")[:, 0]
    assert not bag.complete and 0 < len(raw) <= written
    np.testing.assert_array_equal(raw, np.arange(len(raw)) % 65536)


def test_file_size_limit_stops_a_writer_process_with_a_clear_error(tmp_path):
    """RLIMIT_FSIZE in a child process: write() fails with EFBIG (SIGXFSZ ignored)."""
    script = textwrap.dedent(f"""
        import resource, signal, sys
        signal.signal(signal.SIGXFSZ, signal.SIG_IGN)
        resource.setrlimit(resource.RLIMIT_FSIZE, (20000, 20000))
        from tic_recording.mcap_writer import BagWriter, TopicSpec, RecordingStorageError
        writer = BagWriter({str(tmp_path / 'limited.mcap')!r}, {{"/tactile": TopicSpec("{TACTILE}")}}, chunk_size=2048)
        try:
            for i in range(100000):
                writer.write("/tactile", bytes(64), 10**9 + i)
        except RecordingStorageError as error:
            print("ERROR", error.errno, error)
            sys.exit(3)
    """)
    done = subprocess.run([sys.executable, "-c", script], capture_output=True, text=True, timeout=60)
    assert done.returncode == 3, done.stderr
    assert f"ERROR {errno.EFBIG}" in done.stdout and "ulimit -f" in done.stdout
    assert read_bag(tmp_path / "limited.mcap").counts["/tactile"] > 0


def test_unwritable_folder_is_refused_before_the_rollout(tmp_path):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the recording folder should be")
    with pytest.raises(RecordingStorageError, match="recording folder") as raised:
        prepare_output_dir(blocker / "runs")
    assert raised.value.errno in (errno.ENOTDIR, errno.EEXIST)
    with pytest.raises(RecordingStorageError, match="create recording file"):
        BagWriter(blocker / "x.mcap", {"/tactile": TopicSpec(TACTILE)})


@pytest.mark.skipif(os.geteuid() == 0, reason="root ignores permission bits")
def test_read_only_folder_is_refused(tmp_path):
    folder = tmp_path / "ro"
    folder.mkdir()
    folder.chmod(0o555)
    try:
        with pytest.raises(RecordingStorageError, match="writable"):
            prepare_output_dir(folder)
    finally:
        folder.chmod(0o755)


def test_existing_file_is_never_overwritten(tmp_path, typestore):
    path = tmp_path / "once.mcap"
    write_sample(path, typestore)
    size = path.stat().st_size
    with pytest.raises(RecordingError, match="exists already"):
        BagWriter(path, {"/tactile": TopicSpec(TACTILE)})
    assert path.stat().st_size == size


def test_writer_killed_mid_rollout_leaves_a_file_readable_to_its_last_chunk(tmp_path):
    """SIGKILL a writer process: no footer, no summary, but every complete chunk reads back."""
    path = tmp_path / "killed.mcap"
    n, payload = 600, 100
    script = textwrap.dedent(f"""
        import sys, time
        from tic_recording.mcap_writer import BagWriter, TopicSpec, START_METADATA_NAME
        writer = BagWriter({str(path)!r}, {{"/tactile": TopicSpec("{TACTILE}")}}, chunk_size=1024,
                           max_chunk_age=3600)
        writer.add_metadata(START_METADATA_NAME, {{"experiment": "killed"}})
        for i in range({n}):
            writer.write("/tactile", i.to_bytes(4, "little") + bytes({payload - 4}), 10**9 + i)
        print("written", flush=True)
        time.sleep(60)
    """)
    child = subprocess.Popen([sys.executable, "-c", script], stdout=subprocess.PIPE, text=True)
    try:
        assert child.stdout.readline().strip() == "written"
    finally:
        child.send_signal(signal.SIGKILL)
        child.wait(timeout=10)
    assert child.returncode == -signal.SIGKILL
    bag = read_bag(path)
    assert not bag.complete and "footer" in bag.problem
    assert bag.metadata[START_METADATA_NAME]["experiment"] == "killed"
    raw = bag["/tactile"].raw
    # Only the open chunk is lost: at most one chunk's worth of messages (1024 B / ~130 B each).
    per_chunk = 1024 // (payload + 30) + 1
    assert n - per_chunk <= len(raw) < n
    assert [int.from_bytes(r[:4], "little") for r in raw] == list(range(len(raw)))


def test_truncation_at_any_byte_gives_a_clean_prefix(tmp_path, typestore):
    path = tmp_path / "whole.mcap"
    write_sample(path, typestore, n_tactile=40, n_image=4, chunk_size=600)
    data = path.read_bytes()
    previous = -1
    for cut in range(20, len(data), max(1, len(data) // 97)):
        cut_path = tmp_path / "cut.mcap"
        cut_path.write_bytes(data[:cut])
        bag = read_bag(cut_path)
        raw = bag["/tactile"].array("raw")[:, 0] if "/tactile" in bag else np.array([], int)
        np.testing.assert_array_equal(raw, np.arange(len(raw)))  # a prefix, never garbage
        assert len(raw) >= previous  # more bytes never read fewer messages
        previous = len(raw)
        assert not bag.complete
    assert previous > 0


def test_rollout_file_names():
    assert rollout_file_name("tic", 3, 10) == "tic_trial03_rollout10.mcap"
    assert re.fullmatch(r"visual-rl_trial00_rollout00\.mcap", rollout_file_name("visual-rl", 0, 0))
    # a row's additions are joined by '+', as in the experiment's trial JSONs
    assert rollout_file_name("tic+prev_command_cup", 0, 1) == "tic+prev_command_cup_trial00_rollout01.mcap"
    for bad in ("", "../escape", "a b", "/abs"):
        with pytest.raises(ValueError, match="experiment name"):
            rollout_file_name(bad, 0, 0)
    with pytest.raises(ValueError, match="trial"):
        rollout_file_name("tic", -1, 0)


def test_bag_reader_refuses_a_non_mcap_file(tmp_path):
    from tic_recording.bag_reader import BagReadError

    path = tmp_path / "not.mcap"
    path.write_bytes(b"hello world, not an mcap file at all")
    with pytest.raises(BagReadError, match="not an MCAP"):
        read_bag(path)
    with pytest.raises(FileNotFoundError):
        read_bag(Path(tmp_path / "missing.mcap"))
