"""What `make demo` learned, and where its recordings, report and plots are (the demo's last words).

    python -m tic_experiment.demo_summary results/demo-<time>
"""

from __future__ import annotations

import sys
from pathlib import Path

from tic_common.files import FileFormatError, read_document


def summarise(out: Path) -> str:
    """A few lines for a person: the trial's outcome in the task's terms, then the files to look at."""
    out = Path(out)
    trials = sorted(p for p in out.glob("*.json") if p.is_file())
    if not trials:
        return f"[demo] no trial result in {out}: the trial did not finish (see {out / 'logs'})"
    lines = []
    for path in trials:
        try:
            data = read_document(path, "trial result", "rerun the demo")
        except FileFormatError as error:
            lines.append(f"[demo] {error}")
            continue
        if not isinstance(data, dict):
            lines.append(f"[demo] trial result {path} is not a trial result (a {type(data).__name__}); rerun the demo")
            continue
        rollouts = data.get("rollouts", [])
        status = data.get("status", "?")
        row = "+".join([data.get("strategy", "?"), *data.get("additions", [])])   # e.g. tic+prev_command
        what = f"{row} on the {data.get('object_name', '?')}"
        if rollouts:
            last = rollouts[-1]
            yaws = ", ".join(f"{r['final_yaw_deg']:.0f}" for r in rollouts)
            verdict = {"learned": f"LEARNED the turn after {len(rollouts)} rollouts",
                       "slipped": f"SLIPPED in rollout {last['index']} (the trial ends at the first slip)",
                       "not learned": f"did NOT learn the turn within {len(rollouts)} rollouts"}.get(status, status)
            lines.append(f"[demo] {what}: {verdict}; final yaw per rollout (deg): {yaws}; "
                         f"reactions (E_r > 0.25) per rollout: {[r['reactions'] for r in rollouts]}")
        else:
            lines.append(f"[demo] {what}: {status}, no rollout finished (see {out / 'logs'})")
        lines.append(f"[demo]   trial result: {path}")
    recordings = sorted((out / "recordings").glob("*.mcap")) if (out / "recordings").is_dir() else []
    lines.append(f"[demo]   recordings ({len(recordings)} MCAP files, one per rollout): {out / 'recordings'}")
    report = out / "REPORT.md"
    lines.append(f"[demo]   report: {report}" + ("" if report.exists() else " (not written)"))
    plots = sorted(out.glob("*.png"))
    lines.append("[demo]   plots: " + (", ".join(str(p) for p in plots) if plots else "none"))
    return "\n".join(lines)


def main(argv=None) -> int:
    args = sys.argv[1:] if argv is None else argv
    if len(args) != 1:
        print("usage: python -m tic_experiment.demo_summary <demo output folder>", file=sys.stderr)
        return 2
    print(summarise(Path(args[0])))
    return 0


if __name__ == "__main__":
    sys.exit(main())
