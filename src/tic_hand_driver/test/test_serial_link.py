"""Line assembly and the reconnecting serial link (pty-backed emulated device); plain pytest."""

import threading
import time

import numpy as np
import pytest

from tic_hand_driver import emulators as em
from tic_hand_driver import fsr_board
from tic_hand_driver.protocol import LineFault
from tic_hand_driver.serial_link import LineAssembler, LinkConfig, LinkState, SerialLink


def test_first_fragment_after_connect_is_dropped_as_partial():
    a = LineAssembler()
    lines, faults = a.feed(b"3,512,400\r\n1000,1,2,3\r\n")
    assert lines == ["1000,1,2,3"]
    assert [f.fault for f in faults] == [LineFault.PARTIAL]


def test_line_start_assumed_after_silence():
    a = LineAssembler()
    a.assume_line_start()
    assert a.feed(b"first\r\n") == (["first"], [])


def test_any_chunking_gives_the_same_lines():
    stream = b"".join(f"{i},{i * 3},{i * 7}\r\n".encode() for i in range(200))
    reference = LineAssembler(synced=True).feed(stream)[0]
    rng = np.random.default_rng(3)
    for _ in range(20):
        a = LineAssembler(synced=True)
        cuts = np.sort(rng.choice(np.arange(1, len(stream)), size=40, replace=False))
        lines = []
        for chunk in np.split(np.frombuffer(stream, dtype=np.uint8), cuts):
            lines += a.feed(chunk.tobytes())[0]
        assert lines == reference and len(lines) == 200


def test_oversized_line_dropped_whole_and_stream_resumes():
    a = LineAssembler(max_line=32, synced=True)
    lines, faults = a.feed(b"ok1\n" + b"9" * 100)
    lines2, faults2 = a.feed(b"9" * 100 + b"tail\nok2\n")
    assert lines + lines2 == ["ok1", "ok2"]
    assert [f.fault for f in faults + faults2] == [LineFault.OVERSIZED]      # reported once per line


def test_garbage_bytes_drop_only_their_line():
    a = LineAssembler(synced=True)
    lines, faults = a.feed(b"good\n\xff\xfe1,2\x00,3\nalso good\r\n")
    assert lines == ["good", "also good"]
    assert [f.fault for f in faults] == [LineFault.GARBAGE]


def test_max_line_must_be_sane():
    with pytest.raises(ValueError, match="max_line must be >= 8"):
        LineAssembler(max_line=2)


class Collector:
    def __init__(self):
        self.lines, self.states, self.faults = [], [], []
        self.lock = threading.Lock()

    def on_line(self, line, now):
        with self.lock:
            self.lines.append(line)

    def on_state(self, state, why):
        with self.lock:
            self.states.append(state)

    def on_fault(self, fault):
        with self.lock:
            self.faults.append(fault.fault)

    def samples(self):
        with self.lock:
            return [x for x in self.lines if not x.startswith("#")]


def wait_until(predicate, timeout):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.01)
    return predicate()


def test_link_reconnects_when_the_device_comes_back(tmp_path):
    path = tmp_path / "ttyFSR"
    c = Collector()
    with em.FsrBoardEmulator(path) as board:
        link = SerialLink(LinkConfig(str(path), fsr_board.DEFAULT_BAUD, backoff_min=0.05, backoff_max=0.2),
                          c.on_line, c.on_fault, c.on_state).start()
        try:
            assert wait_until(lambda: len(c.samples()) > 20, 3.0)
            assert c.lines[0].startswith("# tic_fsr_board v1")     # the board rebooted on open: banner first
            board.unplug()
            assert wait_until(lambda: LinkState.DISCONNECTED in c.states, 2.0)
            n_before = len(c.samples())
            time.sleep(0.5)                                         # several failed attempts to reopen
            assert len(c.samples()) == n_before
            assert not link.write_line("x")                         # nothing to write to: says so
            board.replug()
            assert wait_until(lambda: len(c.samples()) > n_before + 20, 3.0)
            assert link.connections == 2 and link.connected
            for line in c.samples():
                fsr_board.parse_line(line)                          # every delivered line is whole
        finally:
            link.stop()
    assert c.states[-1] is LinkState.STOPPED


def test_joining_a_running_stream_drops_the_cut_line(tmp_path):
    path = tmp_path / "ttyFSR"
    c = Collector()
    with em.FsrBoardEmulator(path, reset_on_open=False):
        link = SerialLink(LinkConfig(str(path), fsr_board.DEFAULT_BAUD), c.on_line, c.on_fault, c.on_state).start()
        try:
            assert wait_until(lambda: len(c.samples()) > 10, 3.0)
        finally:
            link.stop()
    for line in c.samples():
        fsr_board.parse_line(line)
    assert c.faults.count(LineFault.PARTIAL) <= 1


def test_a_handler_that_keeps_raising_is_logged_throttled(tmp_path, caplog):
    # a bug hit by every line (200 lines/s) must not flood the log with a traceback per line;
    # reading continues and every failure is still counted
    import logging

    path = tmp_path / "ttyFSR"
    calls = []

    def broken(line, now):
        calls.append(line)
        raise RuntimeError("handler bug")

    caplog.set_level(logging.ERROR, logger="tic_hand_driver.serial_link")
    with em.FsrBoardEmulator(path):
        link = SerialLink(LinkConfig(str(path), fsr_board.DEFAULT_BAUD), broken).start()
        try:
            assert wait_until(lambda: len(calls) > 60, 5.0)
        finally:
            link.stop()
    records = [r for r in caplog.records if "raised" in r.getMessage()]
    assert link.handler_errors >= 60
    # one report per HANDLER_LOG_PERIOD (2 s) at most, however many lines failed
    assert 1 <= len(records) <= 3, len(records)
    assert records[0].exc_info is not None                  # the first report keeps its traceback
