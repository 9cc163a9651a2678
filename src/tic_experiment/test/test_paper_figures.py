"""Figs. 7 and 8 beside the paper's (issue 21): the transcribed tables against the paper's own statements
(sec. V-C/V-D, the issue's reading of Fig. 7), and our summaries against hand-counted trials."""

from __future__ import annotations

import pytest

from tic_bringup.trial import RolloutSummary, TrialResult
from tic_experiment.paper_figures import (
    PAPER_COSTS,
    median_reactions,
    summarise_paper,
    summarise_trials,
    zero_from,
)
from tic_experiment.report import fig7_table, fig8_table, write_report


def _trial(index, status, costs, reactions, strategy="tic", additions=(), obj="cup"):
    rollouts = [RolloutSummary(i + 1, "NOT_IN_GOAL", c, 10.0, n, 0.0, 0.0, "linear")
                for i, (c, n) in enumerate(zip(costs, reactions, strict=True))]
    return TrialResult("e", strategy, obj, index, 1000 + index, status, rollouts, additions=list(additions))


def test_transcribed_fig7_matches_what_the_paper_and_the_issue_say():
    fig7 = summarise_paper(PAPER_COSTS[("cup", "tic")])
    assert fig7.trials == 10 and len(fig7.rollouts_to_learn) == 9        # "learned successfully 9 times out of 10"
    assert (min(fig7.first_costs), max(fig7.first_costs)) == (0.49, 0.94)  # the issue: 0.49-0.94
    assert (min(fig7.rollouts_to_learn), max(fig7.rollouts_to_learn)) == (4, 8)   # the issue: 4-8 rollouts
    assert max(fig7.final_costs_learned) <= 0.04 and min(fig7.final_costs_learned) == 0.01
    # the one not learned ran all 11 rollouts ("the robot performs 11 rollouts but the goal is not reached")
    assert [len(r) for r in PAPER_COSTS[("cup", "tic")].costs].count(11) == 1
    fig11 = PAPER_COSTS[("bottle", "tic")].costs
    assert len(fig11) == 10 and [len(r) for r in fig11].count(11) == 1   # "not learned after 11 rollouts in 10 %"
    fig5 = PAPER_COSTS[("cup", "visuo_tactile")].costs
    assert [len(r) for r in fig5].count(11) == 2   # "in two experiments ... the cup does not reach the goal"


def test_our_summary_and_the_fig7_table():
    trials = [_trial(0, "learned", [0.8, 0.2, 0.03, 0.02], [5, 1, 0, 0]),
              _trial(1, "learned", [0.6, 0.04, 0.01], [3, 0, 0]),
              _trial(2, "slipped", [0.9], [9]),
              _trial(3, "aborted", [], [])]
    s = summarise_trials(trials)
    assert s.trials == 3 and s.first_costs == (0.8, 0.6, 0.9)
    assert s.rollouts_to_learn == (4, 3) and s.final_costs_learned == (0.02, 0.01)
    line = next(x for x in fig7_table(trials).splitlines() if x.startswith("| cup | TIC |"))
    assert "| 0.60-0.90 (median 0.80) | 3-4 (median 3.5) | 0.01-0.02 (median 0.01) |" in line
    assert "Fig. 7: 0.49-0.94 (median 0.72) / 4-8 (median 5)" in line


def test_fig8_median_reactions_with_and_without_er():
    with_er = [_trial(i, "learned", [0.5] * 4, r) for i, r in enumerate(([8, 2, 0, 0], [6, 0, 0, 0], [9, 3, 1, 0]))]
    without = [_trial(i, "not learned", [0.5] * 4, r, additions=("no_Er_cost",))
               for i, r in enumerate(([8, 5, 4, 3], [6, 4, 0, 2], [9, 3, 1, 0]))]
    assert median_reactions(with_er, 4) == [8, 2, 0, 0]
    assert zero_from(median_reactions(with_er, 4)) == 3
    assert zero_from([3.0, 0.0, 1.0, None]) is None and zero_from([2.0, 0.0, None, 0.0]) == 2
    table = fig8_table(with_er + without, max_rollouts=4)
    tic = next(x for x in table.splitlines() if x.startswith("| cup | TIC |"))
    ablated = next(x for x in table.splitlines() if x.startswith("| cup | TIC + no_Er_cost |"))
    assert "| yes | 3 | 8 / 2 | 3 |" in tic and "median of 0 after a few" in tic
    assert "| no | 3 | 8 / 4 | never |" in ablated


def test_report_writes_the_cost_curves_beside_the_paper(tmp_path):
    trials = [_trial(0, "learned", [0.8, 0.1, 0.02], [4, 0, 0]), _trial(1, "slipped", [0.7], [2], strategy="visual")]
    report = write_report(trials, tmp_path, max_rollouts=11)
    text = report.read_text()
    assert "cost_curves_cup_tic.png" in text and (tmp_path / "cost_curves_cup_tic.png").stat().st_size > 0
    assert (tmp_path / "cost_curves_cup_visual.png").exists()
    assert "Fig. 7: 0.49-0.94" in text and "median 0 from rollout" in text
    (tmp_path / "cost_curves_bottle_tic.png").write_bytes(b"old")   # a cell this report does not have
    write_report(trials, tmp_path, max_rollouts=11)
    assert not (tmp_path / "cost_curves_bottle_tic.png").exists()


@pytest.mark.parametrize("key", list(PAPER_COSTS))
def test_every_transcribed_cost_is_a_cost(key):
    for row in PAPER_COSTS[key].costs:
        assert 1 <= len(row) <= 11 and all(0.0 <= c <= 1.0 for c in row)


def test_the_best_row_is_run_by_default_with_its_additions_for_every_strategy():
    from tic_bringup.rollout import Strategy
    from tic_experiment.plan import BEST_ROW, DEFAULT_ROWS, Row

    assert BEST_ROW in DEFAULT_ROWS
    best = Row.parse(BEST_ROW)
    assert best.strategy is Strategy.TIC and best.additions
    for strategy in Strategy:   # every addition of the best row has a row for every strategy
        assert Row.of(strategy, best.additions).name in DEFAULT_ROWS


def test_best_row_table_beside_the_paper_tic_on_the_same_seeds():
    from tic_experiment.report import best_row_table
    from tic_experiment.stats import fisher_exact

    paper = [_trial(i, "learned" if i < 6 else "slipped", [0.5] * 4, [0] * 4) for i in range(10)]
    best = [_trial(i, "learned", [0.5] * 3, [0] * 3, additions=("prev_command",)) for i in range(10)]
    table = best_row_table(paper + best, "tic+prev_command")
    line = next(x for x in table.splitlines() if x.startswith("| cup | TIC + prev_command |"))
    assert "| 10/10 = 100% " in line and "| 0/10 = 0% " in line and "| 3 |" in line
    assert f"{fisher_exact(6, 4, 10, 0):.2g} / {fisher_exact(4, 6, 0, 10):.2g}" in line
    assert "| cup | TIC | 10 | 6/10 = 60% " in table and "| 4 |" in table
    shifted = [_trial(i + 1, "learned", [0.5], [0], additions=("prev_command",)) for i in range(10)]
    assert "(other seeds!)" in best_row_table(paper + shifted, "tic+prev_command")
