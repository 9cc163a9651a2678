"""Artichoke codec, stroke map, command scheduling and the connection hand-shake; plain pytest.

The last tests run the hand-shake over a pseudo-terminal against the emulated firmware
(tic_hand_driver.emulators), through the real SerialLink.
"""

import threading
import time

import numpy as np
import pytest

from tic_hand_driver import artichoke as ak
from tic_hand_driver import emulators as em
from tic_hand_driver.protocol import LineFault, LineRejected
from tic_hand_driver.serial_link import LinkConfig, LinkState, SerialLink

# -- received lines ---------------------------------------------------------------------------------

def test_position_sample_parsed():
    sample = ak.parse_line("50,973,512,0,1023")
    assert isinstance(sample, ak.PositionSample)
    assert sample.raw.tolist() == [50, 973, 512, 0, 1023]


@pytest.mark.parametrize("line, fault", [
    ("50,973,512,0", LineFault.WRONG_FIELD_COUNT),
    ("50,973,512,0,1,2", LineFault.WRONG_FIELD_COUNT),
    ("50,973,5.5,0,1", LineFault.NOT_A_NUMBER),
    ("50,973,-1,0,1", LineFault.NOT_A_NUMBER),
    ("50,973,1024,0,1", LineFault.OUT_OF_RANGE),
    ("50,973," + "9" * 20 + ",0,1", LineFault.OUT_OF_RANGE),    # beyond int64: no OverflowError
])
def test_bad_position_lines_rejected(line, fault):
    with pytest.raises(LineRejected) as info:
        ak.parse_line(line)
    assert info.value.fault is fault


@pytest.mark.parametrize("text, kind, on", [
    ("Open Bionics - Artichoke V1.10", ak.Reply.BANNER, None),
    ("Start up demo mode ON", ak.Reply.STARTUP_DEMO_ON, None),
    ("Demo mode toggled OFF", ak.Reply.DEMO_TOGGLED, False),
    ("Demo mode toggled ON", ak.Reply.DEMO_TOGGLED, True),
    ("Research mode 1 toggled ON", ak.Reply.RESEARCH_TOGGLED, True),
    ("Stop Motors", ak.Reply.MOTORS_STOPPED, None),
    ("Demo mode, enter 'A0' to disable this mode", ak.Reply.DEMO_ACTIVE, None),
    ("Research mode 0, enter 'A10' to disable this mode", ak.Reply.RESEARCH_ACTIVE, None),
    ("F1 P50 S200", ak.Reply.OTHER, None),            # an echo is text, not a sample
    ("Speed 200", ak.Reply.OTHER, None),
])
def test_firmware_text_classified(text, kind, on):
    item = ak.parse_line(text + "\r")
    assert isinstance(item, ak.TextLine) and item.kind is kind and item.on == on


def test_finger_ack_carries_the_finger():
    assert ak.parse_line("Finger 3").value == 3


# -- commands --------------------------------------------------------------------------------------

def test_finger_command_format():
    assert ak.encode_finger_command(1, 50, 200) == "F1 P50 S200"
    assert ak.encode_finger_command(np.int64(4), np.int64(0), 255) == "F4 P0 S255"


@pytest.mark.parametrize("finger, position, speed", [
    (5, 50, 200), (-1, 50, 200), (1, 101, 200), (1, -1, 200), (1, 50, 256), (1, 50.0, 200),
    (1, float("nan"), 200), (True, 50, 200),
])
def test_finger_command_never_out_of_range(finger, position, speed):
    with pytest.raises(ValueError, match="must be an integer in"):
        ak.encode_finger_command(finger, position, speed)


def test_stroke_map_stays_in_reachable_travel_for_any_stroke():
    m = ak.StrokeMap((2, 0, 1), (5, 10, 95), (95, 90, 5))
    rng = np.random.default_rng(0)
    for s in rng.uniform(-3, 3, size=(500, 3)):
        p = m.to_position(s)
        assert np.all((p >= ak.REACHABLE_P_MIN) & (p <= ak.REACHABLE_P_MAX))
    assert m.to_position([0, 0, 0]).tolist() == [5, 10, 95]
    assert m.to_position([1, 1, 1]).tolist() == [95, 90, 5]          # third finger mounted reversed
    with pytest.raises(ValueError, match="3 finite numbers"):
        m.to_position([0.5, np.nan, 0.5])


def test_stroke_map_inverts_the_firmware_position_map():
    # the firmware turns P into counts with Arduino map(P, 0, 100, 0, 1023) (integer division);
    # reading those counts back must give the commanded stroke to within one P step
    m = ak.StrokeMap((3, 1, 4), (10, 10, 10), (90, 90, 90))
    for p in range(10, 91):
        raw = np.zeros(5, dtype=int)
        raw[[3, 1, 4]] = p * 1023 // 100
        assert m.raw_to_stroke(raw) == pytest.approx(m.position_to_stroke(np.full(3, p)), abs=1.0 / 80)


@pytest.mark.parametrize("kwargs, match", [
    ({"finger_index": (0, 0, 1)}, "3 distinct"),
    ({"finger_index": (0, 1, 5)}, "3 distinct"),
    ({"open_position": (0, 10, 10)}, "open_position must be 3 values in 5..95"),
    ({"closed_position": (90, 90, 99)}, "closed_position must be 3 values in 5..95"),
    ({"open_position": (50, 10, 10), "closed_position": (50, 90, 90)}, "must differ"),
])
def test_stroke_map_config_errors(kwargs, match):
    with pytest.raises(ValueError, match=match):
        ak.StrokeMap(**kwargs)


def test_scheduler_first_holds_measured_position_then_largest_error_first():
    s = ak.CommandScheduler(3, deadband=1)
    assert s.next() is None                                   # not active: nothing goes out
    s.activate([30, 40, 50])
    first = [s.next() for _ in range(3)]
    assert sorted(first) == [(0, 30), (1, 40), (2, 50)]       # command = state on activation
    assert s.next() is None
    s.set_target([31, 60, 45])                                # errors 1 (in deadband), 20, 5
    assert s.next() == (1, 60)
    assert s.next() == (2, 45)
    assert s.next() is None


# -- hand-shake, scripted ------------------------------------------------------------------------------

def feed(session, texts, now):
    out = []
    for t in texts:
        o, _ = session.on_line(ak.parse_line(t), now)
        out += o
    return out


def test_handshake_leaves_demo_then_enters_research():
    s = ak.ArtichokeSession(banner_timeout=2.0, quiet_time=0.3, reply_timeout=5.0)
    s.start(0.0)
    assert feed(s, ["Open Bionics - Artichoke V1.10", "Almond board", "Start up demo mode ON"], 0.1) == []
    assert s.tick(0.2)[0] == []                               # start-up text may still be coming
    assert s.tick(0.45)[0] == [ak.DEMO_TOGGLE]
    assert s.state is ak.SessionState.LEAVE_DEMO
    assert feed(s, ["A0", "Demo mode toggled OFF"], 2.0) == [ak.RESEARCH_TOGGLE]
    assert feed(s, ["Research mode 1 toggled ON"], 2.1) == []
    out, events = s.on_line(ak.parse_line("300,400,500,600,700"), 2.11)
    assert s.streaming and events == [ak.SessionEvent.STREAMING_STARTED]


def test_handshake_toggles_again_only_after_seeing_the_wrong_state():
    # EEPROM said research was on but the stream had not started yet: the reply reveals it
    s = ak.ArtichokeSession(banner_timeout=2.0, quiet_time=0.3, reply_timeout=5.0)
    s.start(0.0)
    feed(s, ["Open Bionics - Artichoke V1.10"], 0.1)
    assert s.tick(0.5)[0] == [ak.RESEARCH_TOGGLE]
    assert feed(s, ["Research mode 1 toggled OFF"], 0.6) == [ak.RESEARCH_TOGGLE]
    assert feed(s, ["Research mode 1 toggled ON"], 0.7) == []
    assert not s.streaming


def test_handshake_skips_toggles_when_already_streaming():
    s = ak.ArtichokeSession(banner_timeout=2.0, quiet_time=0.3)
    s.start(0.0)
    feed(s, ["Open Bionics - Artichoke V1.10"] + ["1,2,3,4,5"] * 3, 0.1)
    out, events = s.tick(0.15)
    assert out == [] and s.streaming and events == [ak.SessionEvent.STREAMING_STARTED]


def test_handshake_without_banner_asks_before_toggling():
    s = ak.ArtichokeSession(banner_timeout=1.0, quiet_time=0.3, reply_timeout=5.0)
    s.start(0.0)
    assert s.tick(0.5)[0] == []
    assert s.tick(1.0)[0] == [ak.HELP]
    feed(s, ["F0 O S200   Thumb Open at speed 200", "Demo mode, enter 'A0' to disable this mode"], 1.5)
    assert s.tick(1.9)[0] == [ak.DEMO_TOGGLE]


def test_handshake_timeout_fails_with_reason():
    s = ak.ArtichokeSession(banner_timeout=1.0, reply_timeout=2.0)
    s.start(0.0)
    s.tick(1.0)
    out, events = s.tick(3.1)
    assert s.state is ak.SessionState.FAILED and events == [ak.SessionEvent.HANDSHAKE_FAILED]
    assert "38400" in s.reason


def test_banner_while_streaming_means_firmware_restart():
    s = ak.ArtichokeSession()
    s.start(0.0)
    feed(s, ["Open Bionics - Artichoke V1.10"] + ["1,2,3,4,5"] * 3, 0.1)
    s.tick(0.2)
    assert s.streaming
    _, events = s.on_line(ak.parse_line("Open Bionics - Artichoke V1.10"), 5.0)
    assert events == [ak.SessionEvent.FIRMWARE_RESTARTED] and not s.streaming


# -- hand-shake against the emulated firmware, over a pty --------------------------------------------------

def run_session(emulator_kwargs, tmp_path, timeout=8.0):
    path = tmp_path / "ttyHAND"
    session = ak.ArtichokeSession(banner_timeout=1.0, reply_timeout=3.0)
    lock = threading.Lock()

    def on_line(line, now):
        with lock:
            out, _ = session.on_line(ak.parse_line(line), now)
        for o in out:
            link.write_line(o)

    def on_state(state, why):
        if state is LinkState.CONNECTED:
            with lock:
                session.start(time.monotonic())

    with em.ArtichokeEmulator(path, **emulator_kwargs) as firmware:
        link = SerialLink(LinkConfig(str(path), ak.DEFAULT_BAUD), on_line, on_state=on_state).start()
        try:
            deadline = time.monotonic() + timeout
            while not session.streaming and session.state is not ak.SessionState.FAILED \
                    and time.monotonic() < deadline:
                with lock:
                    out, _ = session.tick(time.monotonic())
                for o in out:
                    link.write_line(o)
                time.sleep(0.02)
        finally:
            link.stop()
        return session, firmware


@pytest.mark.parametrize("demo_on, research_on, expected", [
    (True, False, [b"A0\n", b"A10\n"]),
    (False, False, [b"A10\n"]),
    (True, True, [b"A0\n"]),
    (False, True, []),
])
def test_handshake_over_pty_reaches_research_mode(tmp_path, demo_on, research_on, expected):
    session, firmware = run_session({"demo_on": demo_on, "research_on": research_on}, tmp_path)
    assert session.streaming, session.reason
    assert firmware.received == expected                       # one command per chunk, no blind toggle
    assert firmware.research_on and not firmware.demo_on


def test_handshake_over_pty_without_reset_queries_modes(tmp_path):
    # the board does not reboot on open (no DTR wiring): no banner, so the session asks with '?'
    session, firmware = run_session({"demo_on": True, "reset_on_open": False}, tmp_path)
    assert session.streaming, session.reason
    assert firmware.received == [b"?\n", b"A0\n", b"A10\n"]
