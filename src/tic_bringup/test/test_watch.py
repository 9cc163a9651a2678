"""tic_bringup.watch's words and verdicts, on messages built here (no ROS graph)."""

import math

from tic_bringup.watch import Seen, describe, parse, report
from tic_msgs.msg import HandState, ObjectState, ReactiveState, Tactile


def test_rate_is_messages_over_their_span():
    seen = Seen(times=[10.0 + 0.01 * k for k in range(101)], last=Tactile())
    assert math.isclose(seen.rate(), 100.0, rel_tol=1e-9)
    assert math.isnan(Seen(times=[1.0]).rate())


def test_hand_state_not_ok_fails_and_says_why():
    state = HandState(status=HandState.STATUS_DISCONNECTED, message="serial port lost")
    ok, line = report("hand/state", Seen(times=[0.0, 0.1], last=state), 5.0)
    assert not ok and "DISCONNECTED" in line and "serial port lost" in line and "not OK" in line
    ok, line = report("hand/state", Seen(times=[0.0, 0.1], last=HandState(status=HandState.STATUS_OK)), 5.0)
    assert ok and "status OK" in line and "10.0 Hz" in line


def test_a_silent_topic_names_its_publisher():
    ok, line = report("object/state", Seen(), 2.0)
    assert not ok and "no message in 2 s" in line and "tracker" in line


def test_descriptions_carry_the_units_a_person_checks():
    t = Tactile(force=[1.0, 1.5, 0.8], raw=[600, 700, 500], valid=[True, False, True])
    assert describe(t) == "force [1.00, 1.50, 0.80] N, raw [600, 700, 500], channels [1] not valid"
    o = ObjectState(detected=True, yaw=math.radians(35.0), yaw_std=math.radians(0.5), height=-0.002, quality=0.9)
    assert describe(o) == "yaw 35.0 deg (sigma 0.50), height -2.0 mm, quality 0.90"
    assert describe(ObjectState(detected=False)) == "not detected"
    r = ReactiveState(status=ReactiveState.STATUS_STALE_TACTILE, alpha_slip=0.4, alpha_des=0.5, energy=0.3,
                      reaction=True)
    assert describe(r).startswith("status STALE_TACTILE, alpha_slip 0.400 (desired 0.500), E_r 0.300, REACTION")


def test_unknown_topic_and_bad_duration_are_refused(capsys):
    import pytest

    for argv in (["camera/image_raw"], ["tactile", "--seconds", "0"]):
        with pytest.raises(SystemExit) as exit_info:
            parse(argv)
        assert exit_info.value.code == 2
    err = capsys.readouterr().err
    assert "unknown topic(s) ['camera/image_raw']" in err and "--seconds 0.0: give 0.5-600" in err
    assert parse(["/tactile"]).topics == ["tactile"]
