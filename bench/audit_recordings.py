"""Audit rollout recordings: is every message accounted for, and is each file strictly valid?

    python bench/audit_recordings.py results/demo-*/recordings/*.mcap
    python bench/audit_recordings.py results/demo-*/recordings          # a folder: every .mcap in it

Per file, one row:
* check: `tic_recording.mcap_check` (record order, log time monotonic in file order, chunk ranges,
  message indexes, statistics), "ok" or the number of problems;
* written / lost / dropped / unaccounted: from the end metadata (lost = publication sequence gaps,
  the publishers' own numbering; dropped = memory budget; unaccounted must be 0);
* tail: topics whose last messages were not proven complete at stop;
* xcheck: an independent cross-check between topics: each reactive/state message carries the
  stamp of the tactile sample it answered (status OK or STALE_POLICY); every such stamp inside the
  tactile stream's time span must be a tactile message in the file, unless tactile loss was
  counted (the issue's symptom: reactive/state stamps that /tactile lacks).

Exit code 1 if any file has a problem, an unaccounted message, or a tactile stamp missing without
counted loss.
"""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

from tic_recording.bag_reader import BagReadError, read_bag
from tic_recording.mcap_check import check_mcap
from tic_recording.mcap_writer import END_METADATA_NAME

# the table's columns, in order: every row audit() returns has them (and "problems")
COLUMNS = ("file", "check", "outcome", "written", "lost", "dropped", "unaccounted", "adjusted", "tail", "xcheck")


def audit(path: str) -> tuple[dict, bool]:
    problems = check_mcap(path)
    try:
        bag = read_bag(path)
    except BagReadError as error:   # a damaged file is one bad row; the files after it are still audited
        row = dict.fromkeys(COLUMNS, "-")
        row.update(file=path.rsplit("/", 1)[-1], check="unreadable", problems=[str(error), *problems[:2]])
        return row, True
    end = bag.metadata.get(END_METADATA_NAME, {})
    lost = sum((end.get("lost_before_recorder_counts") or {}).values())
    dropped = sum((end.get("dropped_counts") or {}).values())
    unaccounted = end.get("unaccounted")
    xcheck = "n/a"
    missing_stamps = 0
    if "tactile" in bag and "reactive/state" in bag and len(bag["tactile"]) and len(bag["reactive/state"]):
        tactile = {int(s * 1e9 + 0.5) for s in bag["tactile"].stamp}
        # Only states computed from a tactile sample carry its stamp (OK, or a stale policy); a
        # STALE_TACTILE state is stamped with the time of the check.
        states = bag["reactive/state"]
        from_sample = np.isin(states.array("status"), (0, 2))
        answered = np.array([int(s * 1e9 + 0.5) for s in states.stamp])[from_sample]
        span = (min(tactile), max(tactile))
        inside = answered[(answered >= span[0]) & (answered <= span[1])]
        missing_stamps = int(sum(1 for s in inside if int(s) not in tactile))
        counted = (end.get("lost_before_recorder_counts") or {}).get("/tactile", 0) + \
            (end.get("dropped_counts") or {}).get("/tactile", 0)
        xcheck = "ok" if missing_stamps == 0 else f"{missing_stamps} missing ({counted} counted)"
        if missing_stamps > counted:
            xcheck += " UNACCOUNTED"
    row = {
        "file": path.rsplit("/", 1)[-1], "check": "ok" if not problems else f"{len(problems)} problems",
        "outcome": end.get("outcome", "?"), "written": sum(bag.counts.values()), "lost": lost,
        "dropped": dropped, "unaccounted": unaccounted, "tail": ",".join(end.get("tail_unverified") or []) or "-",
        "adjusted": sum((end.get("log_time_adjusted_counts") or {}).values()), "xcheck": xcheck,
        "problems": problems[:3],
    }
    bad = bool(problems) or unaccounted != 0 or "UNACCOUNTED" in xcheck
    return row, bad


def main(argv: list[str]) -> int:
    if not argv:
        print(__doc__)
        return 2
    paths = []
    for arg in argv:
        path = Path(arg)
        if path.is_dir():
            found = sorted(path.glob("*.mcap"))
            if not found:
                print(f"audit_recordings: {path} is a folder without .mcap files; give rollout recordings "
                      "(results/<run>/recordings or its *.mcap)", file=sys.stderr)
                return 2
            paths += found
        elif path.is_file():
            paths.append(path)
        else:
            print(f"audit_recordings: {path} does not exist; give rollout recordings (.mcap files or their "
                  "folder)", file=sys.stderr)
            return 2
    print(" | ".join(COLUMNS))
    any_bad = False
    for path in map(str, paths):
        row, bad = audit(path)
        any_bad |= bad
        print(" | ".join(str(row[c]) for c in COLUMNS))
        for problem in row["problems"]:
            print(f"    {problem}")
    return 1 if any_bad else 0


if __name__ == "__main__":
    sys.exit(main(sys.argv[1:]))
