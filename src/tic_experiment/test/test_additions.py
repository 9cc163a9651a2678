"""Named additions to the paper's method, the fair visuo-tactile f_des, the learner's fallback when too
few transitions were measured, and the goal judged at the end of the hold."""

import math

import numpy as np
import pytest

from tic_bringup.learning import LearnerSettings, TicLearner, build_cost, f_des, force_at_alpha
from tic_bringup.rollout import Addition, RolloutBuffer, Strategy, policy_slew_rate


def test_additions_parse_in_a_fixed_order_and_reject_unknown_names():
    assert Addition.parse(()) == ()
    assert Addition.parse(["no_Er_cost", "slew_limit"]) == (Addition.SLEW_LIMIT, Addition.NO_ER_COST)
    assert Addition.parse("paper_fdes_2N") == (Addition.PAPER_FDES_2N,)
    with pytest.raises(ValueError, match=r"unknown addition 'slew'.*allowed: \['minimize_search', 'no_Er_cost', "
                                         r"'paper_fdes_2N', 'policy_restarts', 'prev_command', "
                                         r"'random_actions_first', 'rbf_policy', 'slew_limit'\]"):
        Addition.parse(["slew"])
    assert policy_slew_rate(()) == 0.0                 # the paper's law: no slew limit
    assert policy_slew_rate(["slew_limit"]) == pytest.approx(0.15)
    with pytest.raises(ValueError, match="unknown addition"):
        LearnerSettings(additions=("fast",))


def test_policy_kind_is_checked_not_silently_linear():
    from tic_bringup.learning import PolicyKind
    assert LearnerSettings(policy_kind="rbf").policy_kind is PolicyKind.RBF
    assert LearnerSettings().policy_kind is PolicyKind.LINEAR
    with pytest.raises(ValueError, match=r"unknown policy kind 'gaussian'; allowed: \['linear', 'rbf'\]"):
        LearnerSettings(policy_kind="gaussian")


def test_visuo_tactile_f_des_is_the_force_at_alpha_des():
    """The oracle is the reactive law's own alpha_slip (tic_reactive), evaluated at the returned force."""
    from tic_reactive.slip_law import slipping_coefficient

    for scale in (4.87, 5.31):
        f = force_at_alpha(scale, 0.25)
        assert slipping_coefficient((f, f, f), (scale,) * 3) == pytest.approx(0.25, rel=1e-12)
    settings = LearnerSettings(force_scale=4.87)
    assert f_des(settings) == pytest.approx((3.31,) * 3, abs=0.01)   # the "about 3.3 N"
    assert f_des(LearnerSettings(force_scale=4.87, additions=("paper_fdes_2N",))) == (2.0, 2.0, 2.0)
    # The cost is lowest at f_des: one point each side costs more.
    cost = build_cost(Strategy.VISUO_TACTILE_RL, LearnerSettings(force_scale=4.87, phi_des=0.0))
    at = float(cost(np.array([0.0, *f_des(settings)])))
    for delta in (-0.3, 0.3):
        assert float(cost(np.array([0.0, *(np.array(f_des(settings)) + delta)]))) > at
    with pytest.raises(ValueError, match="0 < alpha < 1"):
        force_at_alpha(5.0, 1.0)


def test_no_er_cost_leaves_the_position_term_alone():
    settings = LearnerSettings(force_scale=5.0, phi_des=math.radians(70))
    full = build_cost(Strategy.TIC, settings)
    ablated = build_cost(Strategy.TIC, LearnerSettings(force_scale=5.0, phi_des=math.radians(70),
                                                       additions=("no_Er_cost",)))
    rng = np.random.default_rng(0)
    x = np.column_stack([rng.uniform(-0.5, 1.5, 50), rng.uniform(0, 6, (50, 3))])
    e_p = 1.0 - np.exp(-(x[:, 0] - math.radians(70)) ** 2)          # eq. (3), written out
    np.testing.assert_allclose(ablated(x), e_p, rtol=1e-12)
    alpha = np.exp(-np.sum((x[:, 1:] / 5.0) ** 2, axis=1))             # eq. (6)
    np.testing.assert_allclose(full(x), 0.5 * e_p + 0.5 * np.abs(alpha - 0.25), rtol=1e-12)   # eq. (2)
    # The baselines have no E_r: the addition changes nothing there.
    for strategy in (Strategy.VISUAL_RL, Strategy.VISUO_TACTILE_RL):
        plain, with_it = build_cost(strategy, settings), build_cost(
            strategy, LearnerSettings(force_scale=5.0, phi_des=math.radians(70), additions=("no_Er_cost",)))
        xs = x[:, :1] if strategy is Strategy.VISUAL_RL else x
        np.testing.assert_array_equal(plain(xs), with_it(xs))


def _record(yaw_detected, seed=0):
    rng = np.random.default_rng(seed)
    buffer = RolloutBuffer(0.25)
    for t, seen in enumerate(yaw_detected):
        buffer.add_state([0.1 * t, 3.0, 3.0, 3.0], seen, 0.0, 0)
        if t < len(yaw_detected) - 1:
            buffer.add_action(rng.uniform(0.5, 0.7, 3), [0.6] * 3)
    return buffer.finish(False)


def test_too_few_measured_transitions_give_another_exploratory_rollout_not_an_error():
    bounds = (np.full(3, 0.4), np.full(3, 0.9))
    learner = TicLearner(Strategy.TIC, LearnerSettings(horizon=4, max_policy_iter=2))
    # The marker seen only at the start and in one later step: one measured transition.
    policy = learner.update([_record([True, False, False, True, False, False])], bounds)
    # Another exploratory rollout of the first rollout's kind: the paper's random linear policy.
    assert type(policy).__name__ == "LinearPolicy" and learner.explorations == 1
    assert learner.last_report is None
    # No usable rollout at all (slipped at step 0): explore as well.
    policy = learner.update([_record([True])], bounds)
    assert type(policy).__name__ == "LinearPolicy" and learner.explorations == 2
    # With random_actions_first the exploration is per-step random actions, as its first rollout.
    learner = TicLearner(Strategy.TIC, LearnerSettings(horizon=4, max_policy_iter=2,
                                                       additions=("random_actions_first",)))
    policy = learner.update([_record([True])], bounds)
    assert type(policy).__name__ == "RandomActionPolicy" and learner.explorations == 1


def test_rbf_policy_learns_an_rbf_network_after_the_papers_random_linear_first_rollout():
    bounds = (np.full(3, 0.4), np.full(3, 0.9))
    records = [_record([True] * 6, seed) for seed in (0, 1)]
    for additions, learned in (((), "LinearPolicy"), (("rbf_policy",), "RBFPolicy")):
        settings = LearnerSettings(horizon=4, max_policy_iter=2, n_basis=5, additions=additions)
        learner = TicLearner(Strategy.TIC, settings)
        assert type(learner.initial_policy(bounds, np.random.default_rng(0))).__name__ == "LinearPolicy"
        policy = learner.update(records, bounds)
        assert type(policy).__name__ == learned and learner.last_report is not None
        if learned == "RBFPolicy":
            assert policy.n_basis == 5 and policy.state_dim == 4 and policy.action_dim == 3
            u = np.asarray(policy(np.array([0.2, 3.0, 3.0, 3.0])))
            assert np.all(u >= 0.4 - 1e-12) and np.all(u <= 0.9 + 1e-12)   # squashed into the grasp bounds


def test_goal_is_judged_at_the_end_of_the_hold():
    """The command keeps acting in the hold: the judged yaw is where the object is after it."""
    from tic_bringup.outcome import GoalSpec
    from tic_bringup.rollout import RolloutSettings
    from tic_bringup.trial import RolloutRequest
    from tic_experiment.sim_env import InProcessConfig, InProcessHandEnv

    env = InProcessHandEnv("cup", 1000, InProcessConfig(use_camera=False))
    lower, _ = env.reset(operator_confirmed=True)
    # The policy phase ends mid-turn (one step of 0.25 s with a large differential command).
    request = RolloutRequest(Strategy.VISUAL_RL, RolloutSettings(dt=0.25, horizon=1, hold_time=2.0), "t", 0, 1,
                             {"goal_yaw": GoalSpec().phi_des})
    record, _ = env.run_rollout(lambda x: lower + np.array([0.42, 0.22, 0.22]), request)
    assert not record.slipped
    assert record.hold_end_seen is True
    assert record.final_yaw == pytest.approx(env.model.truth.yaw, abs=1e-9)
    assert record.final_yaw - record.policy_end_yaw > math.radians(10.0)


def test_slip_is_judged_per_rollout_while_the_creep_adds_up():
    """A re-grasp keeps earlier slip; the judge counts only this rollout's slide."""
    from tic_bringup.outcome import GoalSpec
    from tic_bringup.rollout import RolloutSettings
    from tic_bringup.trial import RolloutRequest
    from tic_experiment.sim_env import InProcessConfig, InProcessHandEnv

    env = InProcessHandEnv("cup", 1000, InProcessConfig(use_camera=False))
    lower, _ = env.reset(operator_confirmed=True)
    env.model._slip = 0.006          # 6 mm left over from earlier rollouts: above the 5 mm rule, below a drop
    request = RolloutRequest(Strategy.TIC, RolloutSettings(dt=0.25, horizon=2, hold_time=1.0), "t", 0, 2,
                             {"goal_yaw": GoalSpec().phi_des})
    record, _ = env.run_rollout(lambda x: env.model.hold_stroke, request)
    assert not record.slipped and record.slip_displacement < 0.001
    assert env.model.truth.slip_displacement >= 0.006


def test_prev_command_gives_the_gp_the_command_of_the_step_before_from_the_rollouts_own_start():
    """The in-process environment records the hold stroke the rollout started from; with the addition
    the GP's inputs are (x_t, u_{t-1}, u_t), u_{-1} that hold stroke, and the prediction starts there."""
    from tic_bringup.outcome import GoalSpec
    from tic_bringup.rollout import RolloutSettings
    from tic_bringup.trial import RolloutRequest
    from tic_experiment.sim_env import InProcessConfig, InProcessHandEnv

    env = InProcessHandEnv("cup", 1000, InProcessConfig(use_camera=False))
    bounds = env.reset(operator_confirmed=True)
    request = RolloutRequest(Strategy.TIC, RolloutSettings(dt=0.25, horizon=6, hold_time=0.0), "t", 0, 1,
                             {"goal_yaw": GoalSpec().phi_des})
    learner = TicLearner(Strategy.TIC, LearnerSettings(horizon=4, max_policy_iter=2, additions=("prev_command",)))
    record, _ = env.run_rollout(learner.initial_policy(bounds, np.random.default_rng(0)), request)
    np.testing.assert_array_equal(record.initial_command, env.model.hold_stroke)
    learner.update([record], bounds)
    X, _ = learner._pilco.training_data()
    valid = record.measured_transitions()
    previous = np.vstack([record.initial_command, record.actions[:-1]])[valid]
    np.testing.assert_array_equal(X[:, 4:7], previous)
    np.testing.assert_array_equal(X[:, 7:], record.actions[valid])
    np.testing.assert_array_equal(learner._pilco.initial_action, env.model.hold_stroke)
    assert learner.last_report.prediction.means.shape == (5, 7)      # (x, u_{t-1}) over the horizon
    # A record without its start command (an environment that does not set it) is refused by name.
    record.initial_command = None
    fresh = TicLearner(Strategy.TIC, LearnerSettings(horizon=4, max_policy_iter=2, additions=("prev_command",)))
    with pytest.raises(ValueError, match="initial_command"):
        fresh.update([record], bounds)


def test_minimize_search_runs_the_policy_search_by_minimize_m_s_method_and_only_with_the_addition():
    """The row's learner uses tic_pilco's BFGS line search (pilco-matlab's minimize.m method) with the
    addition and L-BFGS-B without it, on the same rollout; both never end worse than their start."""
    from tic_bringup.outcome import GoalSpec
    from tic_bringup.rollout import RolloutSettings
    from tic_bringup.trial import RolloutRequest
    from tic_experiment.sim_env import InProcessConfig, InProcessHandEnv
    from tic_pilco.optimize import PolicyOptimiser

    env = InProcessHandEnv("cup", 1001, InProcessConfig(use_camera=False))
    bounds = env.reset(operator_confirmed=True)
    request = RolloutRequest(Strategy.TIC, RolloutSettings(dt=0.25, horizon=6, hold_time=0.0), "t", 0, 1,
                             {"goal_yaw": GoalSpec().phi_des})
    first = TicLearner(Strategy.TIC, LearnerSettings(horizon=4, max_policy_iter=3))
    record, _ = env.run_rollout(first.initial_policy(bounds, np.random.default_rng(0)), request)
    used = {}
    for additions in ((), ("minimize_search",)):
        learner = TicLearner(Strategy.TIC, LearnerSettings(horizon=4, max_policy_iter=3, additions=additions))
        learner.update([record], bounds)
        used[additions] = learner._pilco.policy_optimiser
        opt = learner.last_report.optimisation
        assert opt.J <= opt.J_initial and np.isfinite(opt.J)
        assert opt.n_iterations <= 3
    assert used == {(): PolicyOptimiser.LBFGSB, ("minimize_search",): PolicyOptimiser.BFGS_LINE_SEARCH}


@pytest.mark.parametrize("latency, lag_ticks", [(0.0, 0), (0.07, 7)])
def test_camera_latency_takes_each_steps_yaw_that_long_before_the_boundary(latency, lag_ticks):
    """InProcessConfig.camera_latency: the yaw of step t is the truth lag_ticks ticks before step t's
    boundary, as the graph's executor reads a yaw about 70 ms old. Checked against the simulator's
    own truth yaw at every tick (recorded here, not by sim_env)."""
    from tic_bringup.outcome import GoalSpec
    from tic_bringup.rollout import RolloutSettings
    from tic_bringup.trial import RolloutRequest
    from tic_experiment.sim_env import InProcessConfig, InProcessHandEnv

    env = InProcessHandEnv("cup", 1000, InProcessConfig(use_camera=False, camera_latency=latency))
    lower, _ = env.reset(operator_confirmed=True)
    truth_after_tick = []
    tick = env._tick

    def recording_tick(assembler, stats):
        tick(assembler, stats)
        truth_after_tick.append(env.model.truth.yaw)
    env._tick = recording_tick
    ticks_per_step = 25
    request = RolloutRequest(Strategy.VISUAL_RL, RolloutSettings(dt=0.25, horizon=3, hold_time=0.0), "t", 0, 1,
                             {"goal_yaw": GoalSpec().phi_des})
    record, _ = env.run_rollout(lambda x: lower + np.array([0.42, 0.22, 0.22]), request)
    assert record.length == 3
    # settle ticks, then (horizon + 1) steps of 25 ticks; state t > 0 is observed at the end of step t's
    # ticks minus the lag
    settle = len(truth_after_tick) - (request.settings.horizon + 1) * ticks_per_step
    for t in range(1, 4):
        observed_at = settle + (t + 1) * ticks_per_step - lag_ticks - 1
        assert record.states[t][0] == pytest.approx(truth_after_tick[observed_at], abs=1e-12)
    # the object turns: a lag of 7 ticks is a different yaw, so the check above can tell them apart
    boundary = settle + 2 * ticks_per_step - 1
    assert abs(truth_after_tick[boundary] - truth_after_tick[boundary - 7]) > 1e-4
