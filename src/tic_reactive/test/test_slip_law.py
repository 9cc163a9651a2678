"""Plain pytest (no ROS): eqs. (6)-(10) against hand-computed values, and the controller's rules."""

import math

import numpy as np
import pytest

from tic_reactive.calibration import SlipCalibration
from tic_reactive.slip_law import (
    ControllerConfig,
    GraspClass,
    ReactiveController,
    ReactiveStatus,
    SlipLaw,
    classify,
    slipping_coefficient,
)

CAL = SlipCalibration.default()            # 5 N per finger, thresholds 0.3 / 0.7
LOWER, UPPER = (0.3, 0.3, 0.3), (0.9, 0.9, 0.9)


def test_law_matches_hand_computation():
    # f = (2, 3, 4) N, scale 5 N: f_n = (0.4, 0.6, 0.8), ||f_n||^2 = 0.16 + 0.36 + 0.64 = 1.16,
    # alpha = e^-1 * e^-0.16 = 0.367879 * 0.852144 = 0.313486 (eq. 6); e_r = 0.063486 (eq. 9).
    law = SlipLaw(gain=(1.0, 0.5, 2.0), alpha_des=0.25, reaction_threshold=0.25, calibration=CAL)
    r = law.evaluate((2.0, 3.0, 4.0), (0.5, 0.5, 0.5), LOWER, UPPER)
    assert r.alpha_slip == pytest.approx(0.313486, abs=1e-6)
    assert r.error == pytest.approx(0.063486, abs=1e-6)
    assert r.energy == pytest.approx(0.063486, abs=1e-6)          # eq. (10)
    assert r.reaction is False
    np.testing.assert_allclose(r.u_reactive, (0.063486, 0.031743, 0.126972), atol=1e-6)   # eq. (8)
    np.testing.assert_allclose(r.command, (0.563486, 0.531743, 0.626972), atol=1e-6)      # eq. (7)
    assert r.grasp_class is GraspClass.NOT_FIRMLY_HELD            # 0.3 <= 0.313 < 0.7


def test_no_contact_closes_to_the_upper_bound():
    # f = 0: alpha = 1, e_r = 0.75 > 0 (too weak): K e_r = 0.75 closes, clipped at 0.9.
    r = SlipLaw(gain=(1.0, 1.0, 1.0), calibration=CAL).evaluate((0.0, 0.0, 0.0), (0.4, 0.4, 0.4),
                                                                  LOWER, UPPER)
    assert (r.alpha_slip, r.error, r.energy, r.reaction) == (1.0, 0.75, 0.75, True)
    assert r.command == (0.9, 0.9, 0.9)
    assert r.grasp_class is GraspClass.SLIPPED


def test_squeezing_opens_but_never_past_the_registered_grasp():
    # f = 10 N each: ||f_n||^2 = 3 * 4 = 12, alpha = e^-12 = 6.144e-6, e_r = -0.249994: opens.
    r = SlipLaw(gain=(1.0, 1.0, 1.0), calibration=CAL).evaluate((10.0, 10.0, 10.0), (0.4, 0.6, 0.8),
                                                                  LOWER, UPPER)
    assert r.alpha_slip == pytest.approx(6.144212e-6, rel=1e-6)
    np.testing.assert_allclose(r.command, (0.3, 0.350006, 0.550006), atol=1e-6)
    assert r.grasp_class is GraspClass.FIRMLY_HELD


def test_loop_off_is_clipped_policy():
    r = SlipLaw(calibration=CAL).evaluate((0.0, 0.0, 0.0), (0.1, 0.5, 1.0), LOWER, UPPER, active=False)
    assert r.u_reactive == (0.0, 0.0, 0.0)
    assert r.command == (0.3, 0.5, 0.9)
    assert r.energy == 0.75      # E_r is still reported: the learner's cost needs it


def test_slipping_coefficient_equals_numpy_reference():
    rng = np.random.default_rng(0)
    for _ in range(200):
        f, s = rng.uniform(0, 20, 3), rng.uniform(0.5, 10, 3)
        assert slipping_coefficient(f, s) == pytest.approx(np.exp(-np.linalg.norm(f / s) ** 2), rel=1e-12)


@pytest.mark.parametrize("alpha, expected", [
    (0.0, GraspClass.FIRMLY_HELD), (0.2999, GraspClass.FIRMLY_HELD),
    (0.3, GraspClass.NOT_FIRMLY_HELD), (0.6999, GraspClass.NOT_FIRMLY_HELD),
    (0.7, GraspClass.SLIPPED), (1.0, GraspClass.SLIPPED),
])
def test_class_boundaries_follow_fig4(alpha, expected):
    assert classify(alpha, CAL) is expected


def test_command_stays_in_bounds_and_weaker_grip_closes_more():
    rng = np.random.default_rng(1)
    law = SlipLaw(gain=(2.0, 1.0, 0.5), calibration=CAL)
    for _ in range(500):
        lo = rng.uniform(0, 0.5, 3)
        hi = lo + rng.uniform(0, 0.5, 3)
        u_p = rng.uniform(-0.5, 1.5, 3)
        f = rng.uniform(0, 15, 3)
        r = law.evaluate(f, u_p, lo, hi)
        assert np.all(np.asarray(r.command) >= lo) and np.all(np.asarray(r.command) <= hi)
        weaker = law.evaluate(0.5 * f, u_p, lo, hi)
        assert np.all(np.asarray(weaker.command) >= np.asarray(r.command) - 1e-15)


@pytest.mark.parametrize("kwargs, fragment", [
    ({"gain": (1.0, -1.0, 1.0)}, "gain K"), ({"gain": (1.0, 1.0)}, "gain K"),
    ({"alpha_des": 1.0}, "alpha_des"), ({"reaction_threshold": -0.1}, "reaction_threshold"),
])
def test_law_rejects_bad_constants(kwargs, fragment):
    with pytest.raises(ValueError, match=fragment):
        SlipLaw(**kwargs)


def test_enums_match_message_constants():
    msg = pytest.importorskip("tic_msgs.msg")
    for member in GraspClass:
        assert getattr(msg.ReactiveState, "CLASS_" + member.name) == member.value
    for member in ReactiveStatus:
        assert getattr(msg.ReactiveState, "STATUS_" + member.name) == member.value


# ---- controller rules -------------------------------------------------------------------------

def make_controller(**kw):
    cfg = ControllerConfig(law=SlipLaw(gain=(1.0, 1.0, 1.0), calibration=CAL), tactile_timeout=0.05,
                           policy_timeout=0.5, **kw)
    return ReactiveController(cfg)


WEAK = (1.0, 1.0, 1.0)   # ||f_n||^2 = 0.12, alpha = 0.88692, e_r = 0.63692


def test_no_bounds_sends_nothing():
    c = make_controller()
    out = c.step(WEAK, stamp=0.0, now=0.0)
    assert out.status is ReactiveStatus.NO_BOUNDS and out.command is None


def test_ok_path_and_stale_policy():
    c = make_controller()
    c.set_bounds(LOWER, UPPER)
    out = c.step((3.0, 3.0, 3.0), 0.0, 0.001)
    # No policy yet: u_p = lower bound, the reflex acts on it and says the policy is stale.
    # ||f_n||^2 = 3 * 0.36 = 1.08, alpha = 0.339596, e_r = 0.089596, u = 0.3 + 0.089596.
    assert out.status is ReactiveStatus.STALE_POLICY
    np.testing.assert_allclose(out.command, [0.389596] * 3, atol=1e-6)
    c.set_policy((0.4, 0.4, 0.4), now=1.0)
    out = c.step(WEAK, 1.0, 1.001)
    assert out.status is ReactiveStatus.OK
    np.testing.assert_allclose(out.command, [0.9] * 3)     # 0.4 + 0.637 clipped
    out = c.step((5.0, 5.0, 5.0), 1.6, 1.601)              # policy now 0.601 s old
    assert out.status is ReactiveStatus.STALE_POLICY
    assert out.u_policy == (0.4, 0.4, 0.4)                  # the last u_p is held
    # alpha = e^-3 = 0.049787, e_r = -0.200213: u = 0.4 - 0.2002 = 0.199787 -> lower 0.3
    np.testing.assert_allclose(out.command, [0.3] * 3)


def test_stale_tactile_holds_last_safe_command():
    c = make_controller()
    c.set_bounds(LOWER, UPPER)
    c.set_policy((0.5, 0.5, 0.5), now=0.0)
    safe = c.step((4.0, 4.0, 4.0), 0.0, 0.001).command
    late = c.step((0.0, 0.0, 0.0), stamp=0.002, now=0.2)     # 0.198 s old sample
    assert late.status is ReactiveStatus.STALE_TACTILE
    assert late.command == safe
    assert late.alpha_slip == 1.0                            # its measurement is still reported
    future = c.step((0.0, 0.0, 0.0), stamp=1.0, now=0.21)    # clocks disagree
    assert future.status is ReactiveStatus.STALE_TACTILE and future.command == safe


def test_non_finite_or_invalid_sample_rejected_and_held():
    c = make_controller()
    c.set_bounds(LOWER, UPPER)
    c.set_policy((0.5, 0.5, 0.5), now=0.0)
    safe = c.step((4.0, 4.0, 4.0), 0.0, 0.001).command
    for force, valid in [((float("nan"), 1.0, 1.0), (True,) * 3),
                         ((1.0, float("inf"), 1.0), (True,) * 3),
                         ((1.0, 1.0, 1.0), (True, False, True))]:
        out = c.step(force, 0.01, 0.011, valid=valid)
        assert out.status is ReactiveStatus.REJECTED
        assert out.command == safe
        assert math.isnan(out.alpha_slip) and math.isnan(out.energy) and out.reaction is False
    assert c.last_safe_command == safe                       # the bad samples changed nothing


@pytest.mark.parametrize("force", [(-50.0, 4.0, 4.0), (4.0, 1e300, 4.0), (4.0, 4.0, 100.5), (-0.6, 4.0, 4.0)])
def test_physically_impossible_forces_rejected_like_nan(force):
    # taken at face value these give alpha ~ 0 ("firmly held"), e_r < 0 and a command at the lower
    # bound: the hand would open on a broken sensor. They must be held like NaN.
    c = make_controller()
    c.set_bounds(LOWER, UPPER)
    c.set_policy((0.5, 0.5, 0.5), now=0.0)
    safe = c.step(WEAK, 0.0, 0.001).command
    assert safe[0] > 0.5                                     # a weak grip: the reflex closes
    out = c.step(force, 0.01, 0.011)
    assert out.status is ReactiveStatus.REJECTED, out
    assert out.command == safe and "physically possible" in out.reason
    assert math.isnan(out.energy)
    assert c.step((0.2, -0.4, 99.0), 0.02, 0.021).status is ReactiveStatus.OK   # noise and range edge pass


def test_duplicate_and_out_of_order_stamps_are_not_fresh():
    c = make_controller()
    c.set_bounds(LOWER, UPPER)
    c.set_policy((0.5, 0.5, 0.5), now=0.0)
    first = c.step(WEAK, 0.010, 0.011)
    assert first.status is ReactiveStatus.OK
    strong = (4.0, 4.0, 4.0)                                  # would open the fingers if it were used
    for stamp in (0.010, 0.005):                              # the same stamp again, then an older one
        out = c.step(strong, stamp, 0.015)
        assert out.status is ReactiveStatus.STALE_TACTILE, out
        assert out.command == first.command and "duplicate or out of order" in out.reason
    nxt = c.step(strong, 0.020, 0.021)                        # a newer sample is used again
    assert nxt.status is ReactiveStatus.OK and nxt.command != first.command


def test_switching_off_gives_clipped_policy():
    c = make_controller()
    c.set_bounds(LOWER, UPPER)
    c.set_policy((0.1, 0.5, 0.95), now=0.0)
    c.set_enabled(False)
    out = c.step(WEAK, 0.0, 0.001)
    assert out.active is False and out.u_reactive == (0.0, 0.0, 0.0)
    assert out.command == (0.3, 0.5, 0.9)
    c.set_enabled(True)
    on = c.step(WEAK, 0.002, 0.003)
    assert on.active is True
    # e_r = 0.63692: 0.1 + 0.637 = 0.737 (in bounds); 0.5 + 0.637 and 0.95 + 0.637 clip at 0.9.
    np.testing.assert_allclose(on.command, (0.73692, 0.9, 0.9), atol=1e-5)


def test_watchdog_and_bounds_validation():
    c = make_controller()
    assert c.tactile_silent(0.0)
    c.set_bounds(LOWER, UPPER)
    c.step(WEAK, 0.0, 0.0)
    assert not c.tactile_silent(0.04) and c.tactile_silent(0.06)
    assert c.hold().status is ReactiveStatus.STALE_TACTILE
    with pytest.raises(ValueError, match="finger 1"):
        c.set_bounds((0.2, 0.8, 0.2), (0.9, 0.5, 0.9))
    assert c.lower == LOWER                                  # bad bounds changed nothing
    with pytest.raises(ValueError, match="finite"):
        c.set_policy((0.1, float("nan"), 0.2), now=0.0)


def test_new_grasp_makes_the_command_equal_the_hold_state():
    from tic_reactive.slip_law import ControllerConfig, ReactiveController, ReactiveStatus

    controller = ReactiveController(ControllerConfig(enabled=False))
    controller.set_bounds((0.3, 0.3, 0.3), (0.9, 0.9, 0.9))
    controller.set_policy((0.8, 0.8, 0.8), now=0.0)
    controller.step((5.0, 5.0, 5.0), stamp=0.0, now=0.0)       # last safe command 0.8
    controller.new_grasp((0.35, 0.35, 0.35), (0.9, 0.9, 0.9), hold=(0.6, 0.95, 0.1))
    out = controller.step((5.0, 5.0, 5.0), stamp=1.0, now=1.0)
    # The previous rollout's 0.8 is forgotten; the hold stroke, clipped to the new bounds, is held.
    assert out.command == (0.6, 0.9, 0.35)
    assert out.status is ReactiveStatus.STALE_POLICY
    with pytest.raises(ValueError, match="hold stroke"):
        controller.new_grasp((0.3,) * 3, (0.9,) * 3, hold=(float("nan"), 0.5, 0.5))


def test_policy_slew_limit_acts_with_the_loop_on_and_off():
    from tic_reactive.slip_law import ControllerConfig, ReactiveController

    calibration = SlipCalibration.default()
    strong = (10.0, 10.0, 10.0)   # alpha ~ 0: e_r = -0.25, u_r = K e_r with K = 0 below
    # The same command path for every strategy: the limit is not part of the reflex.
    for enabled, expected in ((True, 0.5 + 0.15 * 0.1), (False, 0.5 + 0.15 * 0.1)):
        controller = ReactiveController(ControllerConfig(law=SlipLaw(gain=(0, 0, 0), calibration=calibration),
                                                         policy_slew_rate=0.15, enabled=enabled))
        controller.new_grasp((0.3,) * 3, (0.9,) * 3, hold=(0.5, 0.5, 0.5))
        controller.step(strong, stamp=0.0, now=0.0)            # starts from the hold stroke
        controller.set_policy((0.8, 0.2, 0.5), now=0.0)
        out = controller.step(strong, stamp=0.1, now=0.1)       # 0.1 s later: at most 0.015 of stroke
        assert out.command[0] == pytest.approx(expected)
        assert out.command[1] == pytest.approx(0.5 - 0.015) and out.command[2] == pytest.approx(0.5)
    with pytest.raises(ValueError, match="policy_slew_rate"):
        ControllerConfig(policy_slew_rate=-1.0)
