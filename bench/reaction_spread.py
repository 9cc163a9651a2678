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
import json
from collections import defaultdict
from pathlib import Path

import numpy as np


def _row(data: dict) -> str:
    return "+".join([data["strategy"], *data.get("additions", [])])


def main(argv=None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("folder", help="a folder of Table I trial JSONs (docs/results)")
    p.add_argument("--rows", nargs="+", default=["tic", "tic+no_Er_cost"], help="rows to print (strategy+additions)")
    p.add_argument("--rollouts", type=int, default=6, help="rollout indices to print, from 1")
    a = p.parse_args(argv)
    reactions: dict[tuple[str, str], list[list[int]]] = defaultdict(list)
    files = sorted(Path(a.folder).glob("*_trial*.json"))
    if not files:
        raise SystemExit(f"{a.folder}: no trial JSONs (*_trial*.json) here; give the folder the experiment wrote")
    for path in files:
        try:
            data = json.loads(path.read_text())
            counts = [int(r["reactions"]) for r in data["rollouts"]]
            key = (data["object_name"], _row(data))
        except (json.JSONDecodeError, KeyError, TypeError, ValueError) as error:
            raise SystemExit(f"{path}: not a trial JSON with rollouts[i].reactions ({error}); "
                             "remove it from the folder or rerun its trial") from None
        reactions[key].append(counts)
    print("| object | row | rollout | n | share reacting | mean | p75 | p90 | median |")
    print("|---|---|---|---|---|---|---|---|---|")
    for (obj, row), trials in sorted(reactions.items(), key=lambda kv: (kv[0][0] != "cup", kv[0][1])):
        if row not in a.rows:
            continue
        for i in range(a.rollouts):
            values = np.array([t[i] for t in trials if len(t) > i])
            if values.size == 0:
                break
            print(f"| {obj} | {row} | {i + 1} | {values.size} | {np.mean(values > 0):.0%} | {values.mean():.1f} | "
                  f"{np.percentile(values, 75):.0f} | {np.percentile(values, 90):.0f} | {np.median(values):.0f} |")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
