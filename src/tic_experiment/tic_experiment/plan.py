"""What an experiment runs: Table I rows, seed sets, and one self-contained spec per trial.

A *row* of Table I is a strategy plus zero or more named *additions* ("tic", "tic+slew_limit"); the
additions reach the trial as `args.additions` (a tuple of str), and what each one does is the
simulator's and learner's business (docs/experiment.md).

Seeds: a trial's seed decides the object and sensor randomisation and the learner's random first
policy. It depends on the seed set, the object and the trial index, never on the row, so every row
is compared on the same hands and objects at a trial index.

    tuning      seeds  5000 + 100 * object index + trial (cup  5000-5099,  bottle  5100-5199)
    evaluation  seeds 20000 + 100 * object index + trial (cup 20000-20099, bottle 20100-20199)

The two sets are disjoint, and disjoint from the seeds looked at before issue 13 (1000-1109 and the
issue's 3000-3109). The tuning set holds the seeds the science part of issue 13 tuned on (base
5000). Tune on `--seed-set tuning`; Table I is reported on `--seed-set evaluation` (the default).
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field
from pathlib import Path

from tic_bringup.rollout import Strategy

OBJECTS = ("cup", "bottle")
SEED_SETS = {"tuning": 5_000, "evaluation": 20_000}
OBJECT_STRIDE = 100  # seeds per object within a set: at most this many trials per cell (the old layout)
_ADDITION_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*$")

# The rows `make experiment` runs. The paper's three first, in the paper's order (its method alone, the
# first rollout its randomly initialised linear policy). Then rows with additions, each addition given to
# every strategy so that the report compares like with like (docs/experiment.md says what each does and
# why it is there): slew_limit (issue 13), random_actions_first (pilco-matlab's first rollouts, the
# default until issue 21), no_Er_cost (the paper's Fig. 8 ablation, TIC only: the baselines have no E_r),
# paper_fdes_2N (visuo-tactile only: the baselines' f_des).
PAPER_ROWS = ("visual", "visuo_tactile", "tic")
# The project's best row: the method we would hand a user with a real hand, reported beside the paper's
# TIC on the same seeds (report.best_row_table). TIC whose first rollout applies per-step random actions
# (random_actions_first, pilco-matlab's first rollouts) instead of the paper's random linear policy. At the
# learner's 0.5 s step it learned as many tuning trials as policy_restarts (76 against 74 of 80) in fewer
# rollouts (median 5 against 6; docs/experiment.md, "The project's best row" and "The learner's time step",
# has the tuning-seed evidence and says in which order it was measured). tic+prev_command was the best row
# at the 0.25 s step, where the command of the step before was the hidden state the GP needed. Each
# addition is run for every strategy below.
BEST_ROW = "tic+random_actions_first"
ADDITION_ROWS: tuple[str, ...] = (
    "visual+random_actions_first", "visuo_tactile+random_actions_first", BEST_ROW,
    "visual+policy_restarts", "visuo_tactile+policy_restarts", "tic+policy_restarts",
    "visual+prev_command", "visuo_tactile+prev_command", "tic+prev_command",
    "visual+slew_limit", "visuo_tactile+slew_limit", "tic+slew_limit",
    "tic+no_Er_cost", "visuo_tactile+paper_fdes_2N")
DEFAULT_ROWS = PAPER_ROWS + ADDITION_ROWS


def known_additions() -> tuple[str, ...] | None:
    """The additions the trial implements (an enum in rollout.py, see docs/experiment.md), or None
    when this code has no such enum (names are then only checked for their form)."""
    from tic_bringup import rollout

    enum = getattr(rollout, "Addition", None)
    return None if enum is None else tuple(a.value for a in enum)


@dataclass(frozen=True, order=True)
class Row:
    strategy: Strategy = field(compare=False)
    additions: tuple[str, ...] = ()
    _order: int = field(default=0, repr=False)  # the paper's strategy order, for sorting

    @classmethod
    def of(cls, strategy: Strategy | str, additions=()) -> Row:
        strategy = Strategy(strategy)
        return cls(strategy, tuple(additions), [s for s in Strategy].index(strategy))

    @classmethod
    def parse(cls, text: str) -> Row:
        """ "tic", "tic+slew_limit", "visual+slew_limit+no_Er_cost" -> Row; a clear error otherwise."""
        head, *additions = text.strip().split("+")
        strategies = [s.value for s in Strategy]
        if head not in strategies:
            raise ValueError(f"row {text!r}: unknown strategy {head!r}; a row is a strategy ({', '.join(strategies)}) "
                             "followed by +addition for each addition, e.g. tic+slew_limit")
        known = known_additions()
        for addition in additions:
            if known is not None and addition not in known:
                raise ValueError(f"row {text!r}: unknown addition {addition!r}; known: {', '.join(known) or 'none'}")
            if known is None and not _ADDITION_NAME.match(addition):
                raise ValueError(f"row {text!r}: addition {addition!r} is not a name (letters, digits, _)")
        if len(set(additions)) != len(additions):
            raise ValueError(f"row {text!r}: an addition is named twice")
        return cls.of(head, sorted(additions))

    @property
    def name(self) -> str:
        return "+".join((self.strategy.value, *self.additions))

    @property
    def label(self) -> str:
        return " + ".join((self.strategy.label, *self.additions))

    def sort_key(self):
        return (self.additions, self._order)


def trial_seed(object_name: str, trial: int, base: int) -> int:
    if not 0 <= trial < OBJECT_STRIDE:
        raise ValueError(f"trial index {trial} outside 0..{OBJECT_STRIDE - 1} (the seed sets hold "
                         f"{OBJECT_STRIDE} trials per object)")
    return base + OBJECT_STRIDE * OBJECTS.index(object_name) + trial


def seed_set_name(seed_set: str, seed_base: int | None) -> str:
    return f"custom:{seed_base}" if seed_base is not None else seed_set


@dataclass(frozen=True)
class TrialSpec:
    """Everything one trial needs, picklable (a worker process or a Dask worker gets only this)."""

    object_name: str
    row: str  # Row.name
    strategy: str
    additions: tuple[str, ...]
    trial: int
    seed: int
    seed_set: str
    backend: str
    settings: dict  # dt, horizon, hold_time, max_rollouts, max_policy_iter
    code_version: str  # of the process that planned it; a worker running other code refuses
    config: dict
    config_hash: str
    path: str  # where the trial's JSON goes

    @property
    def name(self) -> str:
        return f"{self.row}_{self.object_name}_trial{self.trial:02d}"


def result_path(out: Path, row: Row, object_name: str, trial: int) -> Path:
    return Path(out) / f"{row.name}_{object_name}_trial{trial:02d}.json"
