import json
from pathlib import Path

import pytest

from tic_bringup.trial import RolloutSummary, TrialResult
from tic_experiment.report import (
    README_BEGIN,
    README_END,
    load_results,
    missing_rows,
    table_one,
    update_readme,
    write_report,
)
from tic_experiment.stats import fisher_exact


def _trial(strategy, index, status, costs, obj="cup", additions=()):
    rollouts = [RolloutSummary(i + 1, "NOT_IN_GOAL", c, 10.0, 3 * (len(costs) - i), 0.0, 0.0, "linear")
                for i, c in enumerate(costs)]
    return TrialResult("e", strategy, obj, index, 1000 + index, status, rollouts, additions=list(additions))


def _row(table, obj, label):
    return next(line for line in table.splitlines() if line.startswith(f"| {obj} | {label} |"))


def test_table_one_rates_intervals_and_fisher():
    results = [_trial("tic", 0, "learned", [0.9, 0.1]), _trial("tic", 1, "slipped", [0.8]),
               _trial("tic", 2, "learned", [0.7, 0.2, 0.1]), _trial("tic", 3, "aborted", []),
               _trial("visual", 0, "slipped", [0.9])]
    table = table_one(results)
    # 3 trials ran to an outcome (the aborted one has its own column): 2/3 learned, 1/3 slipped, with
    # the Wilson intervals 21-94 % and 6-79 % (test_stats checks the interval itself).
    assert _row(table, "cup", "TIC") == ("| cup | TIC | 4 | 2/3 = 67% (21%-94%) | 1/3 = 33% (6%-79%) | 1 | - "
                                         "| 90% / 0% (of 10) |")
    visual = _row(table, "cup", "Visual RL")
    # TIC 2 of 3 learned against Visual 0 of 1: Fisher p = 1 (the table is too small to tell them apart).
    p_learned, p_slipped = fisher_exact(2, 1, 0, 1), fisher_exact(1, 2, 1, 0)
    assert f"| {p_learned:.2g} / {p_slipped:.2g} |" in visual and "| 0% / 100% (of 10) |" in visual


def test_each_object_shows_its_own_paper_figures():
    results = [_trial(s, 0, "learned", [0.5], obj=o) for o in ("cup", "bottle") for s in ("visual", "tic")]
    table = table_one(results)
    assert _row(table, "cup", "TIC").endswith("| 90% / 0% (of 10) |")
    assert _row(table, "bottle", "TIC").endswith("| 80% / 10% (of 10) |")  # sec. V-D, Fig. 11
    assert _row(table, "bottle", "Visual RL").endswith("| not in the paper |")  # never the cup's figures
    assert table.index("| cup |") < table.index("| bottle |")


def test_addition_rows_are_compared_within_their_additions():
    results = [_trial("tic", i, "learned", [0.5], additions=["slew_limit"]) for i in range(10)]
    results += [_trial("visual", i, "slipped", [0.9], additions=["slew_limit"]) for i in range(10)]
    results += [_trial("tic", i, "slipped", [0.5]) for i in range(10)]
    table = table_one(results)
    row = _row(table, "cup", "Visual RL + slew_limit")
    assert f"| {fisher_exact(10, 0, 0, 10):.1e} / {fisher_exact(0, 10, 10, 0):.1e} |" in row
    assert "an addition, not in the paper" in row
    assert missing_rows(results) == ["cup: visuo_tactile+slew_limit"]


def test_report_files_and_round_trip(tmp_path):
    results = [_trial("tic", i, "learned", [0.9, 0.2, 0.1]) for i in range(3)]
    for r in results:
        (tmp_path / f"tic_cup_trial{r.trial:02d}.json").write_text(r.to_json())
    loaded = load_results(tmp_path)
    assert [r.rollouts[0].cost for r in loaded] == [0.9, 0.9, 0.9]
    report = write_report(loaded, tmp_path / "report", command="make experiment")
    text = report.read_text()
    assert "| cup | TIC | 3 | 3/3 = 100% (44%-100%) | 0/3 = 0% (0%-56%) | 0 |" in text
    assert "| cup | TIC | 9 | 6 | 3 |" in text  # median reactions per rollout index
    assert "Reproduce: `make experiment`" in text
    for name in ("costs_cup_tic.png", "reactions.png", "rates.png"):
        assert (tmp_path / "report" / name).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_readme_block_is_rewritten_and_the_rest_kept(tmp_path):
    results = [_trial("tic", i, "learned", [0.9]) for i in range(2)]
    report = write_report(results, tmp_path / "docs" / "results")
    readme = tmp_path / "README.md"
    readme.write_text(f"# title\n\nbefore\n\n{README_BEGIN}\nold table\n{README_END}\n\nafter\n")
    update_readme(readme, report, results)
    text = readme.read_text()
    assert text.startswith("# title\n\nbefore\n\n" + README_BEGIN) and text.endswith(README_END + "\n\nafter\n")
    assert "old table" not in text and "| cup | TIC | 2 | 2/2 = 100%" in text and "`docs/results/REPORT.md`" in text
    update_readme(readme, report, results)
    assert readme.read_text() == text  # idempotent
    readme.write_text("no markers\n")
    with pytest.raises(ValueError, match="needs exactly one generated Table I block"):
        update_readme(readme, report, results)


def test_the_projects_readme_has_its_block(tmp_path):
    readme = tmp_path / "README.md"
    readme.write_text((Path(__file__).resolve().parents[3] / "README.md").read_text())
    results = [_trial("tic", 0, "learned", [0.9])]
    update_readme(readme, write_report(results, tmp_path / "docs" / "results"), results)
    assert "| cup | TIC | 1 | 1/1 = 100%" in readme.read_text()


def test_a_corrupt_result_is_named(tmp_path):
    (tmp_path / "tic_cup_trial00.json").write_text(json.dumps({"nonsense": 1}))
    with pytest.raises(ValueError, match="tic_cup_trial00.json: is not a trial result"):
        load_results(tmp_path)
