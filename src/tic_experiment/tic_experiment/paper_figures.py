"""The paper's per-rollout figures as data, and the same summaries of our trials (report.py prints both).

Figs. 5, 7 and 11 of the paper are tables of the mean cost of every rollout of every trial, coloured
by the trial's outcome. The numbers below are transcribed from them (paper.md); the colours are not
in the text, so each trial's outcome is taken from what the paper says about it:

    Fig. 7  (TIC, cup): 9 of 10 learned; "in one experiment, the robot performs 11 rollouts but the goal
            is not reached yet" (trial 10, the only row of 11). A learned trial stops at the rollout that
            learned it, so its row length is its rollouts to learn.
    Fig. 11 (TIC, bottle): 8 learned, 1 slipped, 1 not learned after 11 rollouts (trial 6, the only row of
            11). Which of the other nine slipped the text does not say: the rollouts-to-learn figure is
            given over those nine rows, with that caveat.
    Fig. 5  (visuo-tactile RL, cup): 1 learned, 2 not learned (the two rows of 11: trials 2 and 5),
            7 slipped; which one learned the text does not say.

Fig. 8 (median reactions, E_r > 0.25, per rollout; five more TIC experiments) has no numbers in the
text, only its shape: "in the first rollouts we have a significant number of reactions", and "the
median number of low-level reactions decreases to 0 after few rollouts".
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

PAPER_FIG7_CUP_TIC = (
    (0.94, 0.17, 0.15, 0.04, 0.07, 0.17, 0.04, 0.02), (0.92, 0.17, 0.04, 0.02), (0.78, 0.07, 0.05, 0.04, 0.02),
    (0.75, 0.04, 0.04, 0.03), (0.75, 0.17, 0.04, 0.03), (0.69, 0.08, 0.05, 0.02), (0.6, 0.14, 0.06, 0.15, 0.01),
    (0.56, 0.1, 0.17, 0.16, 0.14, 0.15, 0.04, 0.02), (0.5, 0.12, 0.1, 0.1, 0.05, 0.03),
    (0.49, 0.2, 0.09, 0.15, 0.16, 0.1, 0.18, 0.17, 0.16, 0.09, 0.19))
PAPER_FIG11_BOTTLE_TIC = (
    (0.92, 0.1, 0.12, 0.09, 0.12, 0.11, 0.03), (0.85, 0.14, 0.11, 0.12, 0.08, 0.07, 0.07, 0.03),
    (0.78, 0.11, 0.06, 0.04, 0.02), (0.72, 0.13, 0.09, 0.1, 0.08, 0.03), (0.7, 0.08, 0.05, 0.03),
    (0.69, 0.24, 0.23, 0.11, 0.11, 0.1, 0.1, 0.08, 0.09, 0.05, 0.06), (0.67, 0.15, 0.08, 0.07, 0.03),
    (0.65, 0.09, 0.08, 0.06, 0.05, 0.05, 0.07, 0.02), (0.6, 0.08, 0.09, 0.06, 0.06),
    (0.56, 0.19, 0.09, 0.04, 0.1, 0.07, 0.06, 0.02))
PAPER_FIG5_CUP_VISUO_TACTILE = (
    (1.0,), (0.94, 0.18, 0.11, 0.04, 0.07, 0.08, 0.17, 0.19, 0.13, 0.25, 0.19), (0.92, 0.12, 0.18, 0.07, 0.15, 0.13),
    (0.87, 0.07, 0.13, 0.05, 0.11, 0.09, 0.15), (0.78, 0.19, 0.13, 0.15, 0.21, 0.15, 0.13, 0.2, 0.17, 0.11, 0.05),
    (0.72, 0.23), (0.51, 0.11, 0.09, 0.09, 0.03), (0.51, 0.08, 0.09, 0.18, 0.11), (0.5, 0.04, 0.15, 0.03),
    (0.44, 0.03))
PAPER_FIG8_TEXT = ("reactions in the first rollouts, then a median of 0 after a few (no numbers in the text; "
                   "five TIC experiments on the cup)")


@dataclass(frozen=True)
class PaperCosts:
    figure: str
    costs: tuple[tuple[float, ...], ...]
    learned_rows: tuple[int, ...] | None   # 0-based rows known to be learned; None: not known row by row
    note: str = ""


# (object, strategy) -> the paper's per-rollout cost table
PAPER_COSTS = {
    ("cup", "tic"): PaperCosts("Fig. 7", PAPER_FIG7_CUP_TIC, tuple(range(9))),
    ("bottle", "tic"): PaperCosts("Fig. 11", PAPER_FIG11_BOTTLE_TIC, None,
                                  "rollouts to learn over the 9 rows shorter than 11 (one of them slipped)"),
    ("cup", "visuo_tactile"): PaperCosts("Fig. 5", PAPER_FIG5_CUP_VISUO_TACTILE, None,
                                         "1 learned, 7 slipped: rollouts to learn not known row by row"),
}


@dataclass(frozen=True)
class CostSummary:
    """What Figs. 5/7/11 show, in numbers: the first rollout's cost, the rollouts a learned trial took,
    and the last cost of a learned trial."""

    trials: int
    first_costs: tuple[float, ...]
    rollouts_to_learn: tuple[int, ...]
    final_costs_learned: tuple[float, ...]

    @staticmethod
    def _range(values, fmt) -> str:
        if not values:
            return "-"
        return f"{format(min(values), fmt)}-{format(max(values), fmt)} (median {format(float(np.median(values)), fmt)})"

    def text(self) -> tuple[str, str, str]:
        return (self._range(self.first_costs, ".2f"), self._range(self.rollouts_to_learn, ".3g"),
                self._range(self.final_costs_learned, ".2f"))


def summarise_trials(trials) -> CostSummary:
    """CostSummary of our TrialResults (aborted trials and trials without rollouts left out)."""
    done = [t for t in trials if t.rollouts and t.status != "aborted"]
    learned = [t for t in done if t.status == "learned"]
    return CostSummary(len(done), tuple(t.rollouts[0].cost for t in done), tuple(len(t.rollouts) for t in learned),
                       tuple(t.rollouts[-1].cost for t in learned))


def summarise_paper(paper: PaperCosts, max_rollouts: int = 11) -> CostSummary:
    rows = paper.costs
    if paper.learned_rows is not None:
        learned = [rows[i] for i in paper.learned_rows]
    elif paper.figure == "Fig. 11":   # every row that ended before the last rollout (one slipped, see above)
        learned = [r for r in rows if len(r) < max_rollouts]
    else:
        learned = []
    return CostSummary(len(rows), tuple(r[0] for r in rows), tuple(len(r) for r in learned),
                       tuple(r[-1] for r in learned))


def median_reactions(trials, max_rollouts: int = 11) -> list[float | None]:
    """The median of the reactions (E_r > 0.25 samples) per rollout index over the trials that reached it."""
    out = []
    for i in range(1, max_rollouts + 1):
        values = [r.reactions for t in trials for r in t.rollouts if r.index == i]
        out.append(float(np.median(values)) if values else None)
    return out


def zero_from(medians: list[float | None]) -> int | None:
    """The first rollout index from which the median stays 0 (over the rollouts that have one), or None."""
    known = [(i + 1, m) for i, m in enumerate(medians) if m is not None]
    for k, (index, _) in enumerate(known):
        if all(m == 0 for _, m in known[k:]):
            return index
    return None
