"""Fig. 8 beyond the median: how many rollouts react, and how much, rollout by rollout.

    python bench/reaction_spread.py docs/results --rows tic tic+no_Er_cost tic+policy_restarts

The report's Fig. 8 table is the median of the reactions (E_r > 0.25) per rollout, the paper's statistic.
When fewer than half of the first rollouts react the median is 0 from rollout 1 on, whatever the rest
do, so this prints per object, row and rollout index: the share of trials whose rollout reacted at all,
the mean count and the 75th and 90th percentiles. The trials are the Table I trial JSONs (`rollouts[i].
reactions`); a trial that ended before rollout i does not count there (n says how many did).
"""

from __future__ import annotations

import argparse

import numpy as np

from tic_common.files import FileFormatError
from tic_experiment.plan import Row
from tic_experiment.report import group, load_results


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", help="a folder of Table I trial JSONs (docs/results)")
    p.add_argument("--rows", nargs="+", default=["tic", "tic+no_Er_cost"], help="rows to print (strategy+additions)")
    p.add_argument("--rollouts", type=int, default=6, help="rollout indices to print, from 1")
    a = p.parse_args(argv)
    try:
        rows = {Row.parse(text) for text in a.rows}
        results = load_results(a.folder)     # the report's reader: a bad file is named, with what to do
    except (ValueError, FileFormatError) as error:
        raise SystemExit(str(error)) from None
    if not results:
        raise SystemExit(f"{a.folder}: no trial JSONs (*trial*.json) here; give the folder the experiment wrote")
    print("| object | row | rollout | n | share reacting | mean | p75 | p90 | median |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (obj, row), trials in group(results).items():
        if row not in rows:
            continue
        for i in range(a.rollouts):
            values = np.array([t.rollouts[i].reactions for t in trials if len(t.rollouts) > i])
            if values.size == 0:
                break
            print(f"| {obj} | {row.name} | {i + 1} | {values.size} | {np.mean(values > 0):.0%} | {values.mean():.1f} | "
                  f"{np.percentile(values, 75):.0f} | {np.percentile(values, 90):.0f} | {np.median(values):.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
