"""experiment: the paper's Table I experiment (sec. V), with tables and plots.

    ./tic run tic_bringup experiment                         # 3 strategies x 2 objects x 10 trials
    ./tic run tic_bringup experiment --strategies tic --objects cup --trials 1   # one TIC trial

Each trial is a fresh graph: sim_hand (object preset and randomisation from the trial's seed),
tracker, reactive_node, rollout_executor (records every rollout to MCAP) and the learner, started
as separate processes (tic_bringup.launch). `--backend inprocess` runs the same pure modules in one
process without ROS (sim_env), much faster than real time, for the full table.
Results are resumable: a trial whose JSON exists is not run again. Progress goes to stdout; the
report (REPORT.md, PNGs) to the output folder.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path

from tic_bringup.launch import Graph, NodeDied
from tic_bringup.outcome import TrialStatus
from tic_bringup.report import load_results, write_report
from tic_bringup.rollout import Addition, RolloutSettings, Strategy
from tic_bringup.trial import TrialResult

OBJECTS = ("cup", "bottle")


def goal_yaw(object_name: str) -> float:
    """[rad] phi_des relative to the grasp, from the object file (cup 0 -> 70 deg: +70 deg; bottle
    70 -> 10 deg: -60 deg). The tracker's yaw is relative to its reference at the grasp too."""
    from tic_objects.objects import load_object

    return load_object(object_name).goal_turn_rad


def trial_seed(object_name: str, strategy: Strategy, trial: int, base: int) -> int:
    # The same object randomisation for every strategy at a trial index: strategies are compared on
    # the same ten hands-and-objects; the learner's own seed differs per strategy through its name.
    return base + 100 * OBJECTS.index(object_name) + trial


def start_rollout_nodes(graph: Graph, object_name: str, seed: int, record: bool, record_dir: Path,
                        executor_parameters: dict | None = None, additions=()) -> None:
    """What a rollout runs on: sim_hand, tracker, reactive_node and rollout_executor for one object.

    The trial's learner, the tests and the benchmarks that drive rollouts themselves all start it here.
    additions: the row's named additions (rollout.Addition); slew_limit sets the reactive node's
    policy_slew_rate (the command path of every strategy), the others act in the learner.
    """
    from tic_bringup.rollout import policy_slew_rate
    from tic_objects.objects import load_object

    spec = load_object(object_name)
    graph.start("tic_hand_driver", "sim_hand", "sim_hand", {"object": object_name, "seed": seed, "randomise": True})
    # The tracker knows the object file's nominal radius (as one would measure it), not the trial's,
    # and the file's marker layout (a tracker without the parameter ignores it).
    graph.start("tic_tracker", "tracker", "tracker", {"cylinder_radius": spec.marker_cylinder_radius_m,
                                                      "marker_id": spec.markers[0].id,
                                                      "marker_layout_file": str(spec.path)})
    graph.start("tic_reactive", "reactive_node", "reactive", {"calibration_file": str(calibration_file(object_name)),
                                                              "policy_slew_rate": policy_slew_rate(additions)})
    graph.start("tic_bringup", "rollout_executor", "rollout_executor",
                {"record": record, "record_dir": str(record_dir), "goal_yaw": goal_yaw(object_name),
                 "slip_source": "truth", **(executor_parameters or {})})


def run_graph_trial(args, object_name: str, strategy: Strategy, trial: int, seed: int, out: Path) -> TrialResult:
    name = f"{strategy.value}_{object_name}"
    logs = out / "logs" / f"{name}_trial{trial:02d}"
    result_path = out / f"{name}_trial{trial:02d}.json"
    goal = goal_yaw(object_name)
    env = dict(os.environ)
    with Graph(logs, env=env) as graph:
        additions = [a.value for a in Addition.parse(getattr(args, "additions", ()))]
        start_rollout_nodes(graph, object_name, seed, args.record, out / "recordings", additions=additions)
        learner = graph.start("tic_bringup", "learner", "learner", {
            **({"additions": additions} if additions else {}),
            "strategy": strategy.value, "object_name": object_name, "trial": trial, "seed": seed,
            "experiment": name, "output": str(result_path), "dt": args.dt, "horizon": args.horizon,
            "hold_time": args.hold_time, "max_rollouts": args.max_rollouts, "goal_yaw": goal,
            "max_policy_iter": args.max_policy_iter, "force_scale": force_scale(object_name)})
        budget = args.max_rollouts * (args.horizon * args.dt + args.hold_time + 120.0) + 120.0
        graph.wait(learner, timeout=budget, on_line=_show_progress)
    if not result_path.exists():
        raise NodeDied(f"the learner wrote no result; see {logs / 'learner.log'}")
    return TrialResult.from_dict(json.loads(result_path.read_text()))


def _show_progress(line: str) -> None:
    """Echo the learner's per-rollout lines (its log has them after the logger's prefix)."""
    if "] rollout " in line or "aborted" in line:
        print("   " + line.split("]: ", 1)[-1], flush=True)


def calibration_file(object_name: str) -> Path:
    """The slip calibration the object file names (the reactive node and the TIC cost load it)."""
    from tic_objects.objects import load_object

    return load_object(object_name).slip_calibration_file


def force_scale(object_name: str) -> float:
    """[N] the TIC cost's alpha_slip normalisation: the same calibration the reactive node loads."""
    from tic_reactive.calibration import SlipCalibration

    return float(SlipCalibration.load(calibration_file(object_name)).force_scale.mean())


def parse_args(argv):
    p = argparse.ArgumentParser(prog="experiment", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--backend", choices=("graph", "inprocess"), default="graph")
    p.add_argument("--objects", nargs="+", choices=OBJECTS, default=list(OBJECTS))
    p.add_argument("--strategies", nargs="+", choices=[s.value for s in Strategy], default=[s.value for s in Strategy])
    p.add_argument("--trials", type=int, default=10, help="trials per strategy and object (paper: 10)")
    p.add_argument("--first-trial", type=int, default=0)
    p.add_argument("--max-rollouts", type=int, default=11, help="paper: 11")
    p.add_argument("--dt", type=float, default=RolloutSettings.dt)
    p.add_argument("--horizon", type=int, default=RolloutSettings.horizon)
    p.add_argument("--hold-time", type=float, default=RolloutSettings.hold_time, help="paper: 10 s")
    p.add_argument("--max-policy-iter", type=int, default=40)
    p.add_argument("--seed-base", type=int, default=1000)
    p.add_argument("--out", type=Path, default=Path("results/experiment"))
    p.add_argument("--no-record", dest="record", action="store_false", help="do not record rollouts to MCAP")
    return p.parse_args(argv)


def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    args.out.mkdir(parents=True, exist_ok=True)
    plan = [(o, Strategy(s), t) for o in args.objects for s in args.strategies
            for t in range(args.first_trial, args.first_trial + args.trials)]
    started = time.monotonic()
    failures = 0
    for n, (object_name, strategy, trial) in enumerate(plan, 1):
        name = f"{strategy.value}_{object_name}_trial{trial:02d}"
        path = args.out / f"{name}.json"
        if path.exists():
            print(f"[{n}/{len(plan)}] {name}: done before ({json.loads(path.read_text())['status']})", flush=True)
            continue
        elapsed = time.monotonic() - started
        print(f"[{n}/{len(plan)}] {name}: starting ({elapsed / 60:.1f} min elapsed)", flush=True)
        seed = trial_seed(object_name, strategy, trial, args.seed_base)
        try:
            if args.backend == "graph":
                result = run_graph_trial(args, object_name, strategy, trial, seed, args.out)
            else:
                from tic_bringup.sim_env import run_inprocess_trial

                result = run_inprocess_trial(args, object_name, strategy, trial, seed)
                path.write_text(result.to_json())
        except (NodeDied, TimeoutError) as error:
            failures += 1
            print(f"[{n}/{len(plan)}] {name}: ABORTED: {error}", file=sys.stderr, flush=True)
            continue
        print(f"[{n}/{len(plan)}] {name}: {result.status} after {len(result.rollouts)} rollouts "
              f"({result.wall_seconds:.0f} s)", flush=True)
        if result.status == TrialStatus.ABORTED.value:
            failures += 1
    report = write_report(load_results(args.out), args.out, args.max_rollouts)
    print(f"report: {report}")
    print(report.read_text().split("## Median")[0])
    return 1 if failures else 0


if __name__ == "__main__":
    sys.exit(main())
