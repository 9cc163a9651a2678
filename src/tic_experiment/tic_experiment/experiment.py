"""experiment: the paper's Table I experiment (sec. V), with statistics, provenance and plots.

    make experiment                                          # Table I into docs/results, README's table
    ./tic run tic_experiment experiment --backend inprocess --rows tic tic+slew_limit --objects cup --trials 5
    ./tic run tic_experiment experiment --strategies tic --objects cup --trials 1   # one TIC trial, full graph

Rows: a strategy plus named additions ("tic", "visual+slew_limit"; docs/experiment.md); `--strategies`
is the shorthand for rows without additions. Seeds: `--seed-set evaluation` (default, the reported
Table I) or `tuning`, disjoint (tic_experiment.plan); every row gets the same seeds at a trial index.

Backends: `graph` starts each trial as a fresh node graph (sim_hand, tracker, reactive_node,
rollout_executor recording every rollout to MCAP, learner; real time, one trial at a time); with
`--hand real --hand-driver-config <yaml>` the graph runs on the rig: hand_driver in place of
sim_hand, the tracker on the camera driver's topics (`--camera-ns`), slip judged by vision.
The reflex's K and alpha_des (`--gain`, `--alpha-des`; reactive_node's defaults otherwise) are the
rig's choice: Table I's rows on an identified simulator at a few values tell which (docs/hardware.md).
`inprocess` runs the same pure modules without ROS (sim_env) on the simulator's clock, spread over
`--workers` processes or, with `--dask-scheduler tcp://host:8786`, over a Dask cluster.

Resumable: a trial whose JSON exists with the same configuration hash (code, settings, object files,
seed; tic_experiment.provenance) is not run again; a JSON from other code or configuration stops the run
with the differences named, unless `--force-rerun`. A trial that raises is recorded as "aborted" with
its error; the run goes on, and the exit code is 1 when any trial was aborted.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from pathlib import Path

from tic_bringup.launch import Graph, NodeDied, stops_cleanly
from tic_bringup.learning import LearnerSettings
from tic_bringup.outcome import TrialStatus
from tic_bringup.rollout import GRAPH_CAMERA_LATENCY_S, RolloutSettings, Strategy
from tic_bringup.trial import TrialResult
from tic_common.files import (
    FileFormatError,
    OutputError,
    atomic_write,
    check_writable_dir,
    check_writable_file,
    read_document,
)
from tic_experiment.plan import (  # noqa: F401 - the rows are re-exported for the benchmarks and docs
    ADDITION_ROWS,
    DEFAULT_ROWS,
    OBJECTS,
    PAPER_ROWS,
    SEED_SETS,
    Row,
    TrialSpec,
    result_path,
    seed_set_name,
)
from tic_experiment.plan import trial_seed as plan_trial_seed


def trial_seed(object_name: str, strategy: Strategy, trial: int, base: int) -> int:
    """The seed of a trial (tic_experiment.plan.trial_seed; kept with this signature for the benchmarks):
    the same for every strategy at a trial index, so strategies meet the same hands and objects."""
    return plan_trial_seed(object_name, trial, base)


def start_rollout_nodes(graph: Graph, obj, seed: int, record: bool, record_dir: Path,
                        executor_parameters: dict | None = None, additions=(), randomise: bool = True,
                        reflex_parameters: dict | None = None, hand: HandBackend | None = None) -> None:
    """What a rollout runs on: sim_hand, tracker, reactive_node and rollout_executor for one object
    (a tic_objects ObjectSpec, or its name, loaded here once).

    The trial's learner, the tests and the benchmarks that drive rollouts themselves all start it here.
    additions: the row's named additions (rollout.Addition); slew_limit sets the reactive node's
    policy_slew_rate (the command path of every strategy), the others act in the learner.
    randomise: sim_hand's constants drawn from the seed (a trial's hand); False: the object file's own.
    reflex_parameters: reactive_node's gain / alpha_des when the run sets them (--gain, --alpha-des).
    hand: the real rig (HandBackend.real): hand_driver with its parameters instead of sim_hand, the
    tracker remapped to the camera driver's topics, and slip judged by vision (no sim/truth there).
    """
    from tic_bringup.rollout import policy_slew_rate
    from tic_objects.objects import load_object

    spec = obj if hasattr(obj, "physical") else load_object(obj)
    camera = None
    if hand is not None and hand.real:
        graph.start("tic_hand_driver", "hand_driver", "hand_driver", hand.driver_parameters)
        camera = {f"camera/{topic}": f"{hand.camera_ns}/{topic}" for topic in ("image_raw", "camera_info")}
    else:
        graph.start("tic_hand_driver", "sim_hand", "sim_hand",
                    {"object": spec.name, "seed": seed, "randomise": randomise})
    # The tracker knows the object file's nominal radius (as one would measure it), not the trial's,
    # and the file's marker layout (a tracker without the parameter ignores it).
    graph.start("tic_tracker", "tracker", "tracker", {"cylinder_radius": spec.marker_cylinder_radius_m,
                                                      "marker_id": spec.markers[0].id,
                                                      "marker_layout_file": str(spec.path)}, camera)
    graph.start("tic_reactive", "reactive_node", "reactive", {"calibration_file": str(spec.slip_calibration_file),
                                                              "policy_slew_rate": policy_slew_rate(additions),
                                                              **(reflex_parameters or {})})
    graph.start("tic_bringup", "rollout_executor", "rollout_executor",
                {"record": record, "record_dir": str(record_dir), "goal_yaw": spec.goal_turn_rad,
                 "slip_source": "vision" if camera else "truth", **(executor_parameters or {})})


def run_graph_trial(args, spec: TrialSpec, out: Path) -> TrialResult:
    from tic_objects.objects import load_object

    strategy = Strategy(spec.strategy)
    name = f"{spec.row}_{spec.object_name}"
    logs = out / "logs" / spec.name
    result_path = Path(spec.path)
    obj = load_object(spec.object_name)   # once per trial; everything below takes it from here
    goal = obj.goal_turn_rad
    learner_parameters = {
        "strategy": strategy.value, "object_name": spec.object_name, "trial": spec.trial, "seed": spec.seed,
        "experiment": name, "output": str(result_path), "dt": args.dt, "horizon": args.horizon,
        "hold_time": args.hold_time, "max_rollouts": args.max_rollouts, "goal_yaw": goal,
        "max_policy_iter": args.max_policy_iter, "force_scale": force_scale(obj)}
    if spec.additions:  # a string list parameter of the learner and the executor (docs/experiment.md)
        learner_parameters["additions"] = list(spec.additions)
    reflex = reflex_parameters(args)
    if "alpha_des" in reflex:   # the TIC cost's E_r and the visuo-tactile f_des follow the reflex's set point
        learner_parameters["alpha_des"] = reflex["alpha_des"]
    with Graph(logs, env=dict(os.environ)) as graph:
        start_rollout_nodes(graph, obj, spec.seed, args.record, out / "recordings",
                            additions=list(spec.additions), reflex_parameters=reflex,
                            hand=getattr(args, "hand_backend", None))
        learner = graph.start("tic_bringup", "learner", "learner", learner_parameters)
        budget = args.max_rollouts * (args.horizon * args.dt + args.hold_time + 120.0) + 120.0
        graph.wait(learner, timeout=budget, on_line=_show_progress)
    if not result_path.exists():
        raise NodeDied(f"the learner wrote no result; see {logs / 'learner.log'}")
    return TrialResult.from_dict(read_document(result_path, "trial result"))


def reflex_parameters(args) -> dict:
    """reactive_node's gain and alpha_des when the run sets them (--gain, --alpha-des), else {}."""
    out = {}
    if getattr(args, "gain", None):
        out["gain"] = [float(k) for k in (args.gain * 3 if len(args.gain) == 1 else args.gain)]
    if getattr(args, "alpha_des", None) is not None:
        out["alpha_des"] = float(args.alpha_des)
    return out


class HandBackend:
    """Which hand the graph backend runs on: the simulator (default) or the rig (--hand real), with the
    hand_driver parameters read once from --hand-driver-config and the camera driver's namespace."""

    def __init__(self, real: bool, driver_config: Path | None = None, camera_ns: str = "camera"):
        self.real, self.camera_ns, self.driver_parameters = real, camera_ns.rstrip("/") or "camera", {}
        if real:
            self.driver_parameters = load_driver_parameters(driver_config)


def load_driver_parameters(path: Path) -> dict:
    """hand_driver's parameters from a YAML file: a flat mapping, or ROS's {node: {ros__parameters: {...}}}
    (src/tic_hand_driver/config/hand_driver.yaml). A clear error names the file and what is wrong."""
    import yaml

    try:
        data = yaml.safe_load(Path(path).read_text())
    except OSError as error:
        raise FileFormatError(Path(path), "", f"cannot be read ({error.strerror})",
                              "give the hand_driver parameter file (docs/hardware.md, step 10)",
                              "hand_driver parameters") from None
    except yaml.YAMLError as error:
        raise FileFormatError(Path(path), "", f"is not YAML ({error})", "fix the file",
                              "hand_driver parameters") from None
    if isinstance(data, dict) and len(data) == 1:
        (inner,) = data.values()
        if isinstance(inner, dict) and isinstance(inner.get("ros__parameters"), dict):
            data = inner["ros__parameters"]
    if not isinstance(data, dict) or not data:
        raise FileFormatError(Path(path), "", "holds no parameter mapping",
                              "write hand_driver's parameters (hand_port, fsr_port, ...) as a mapping",
                              "hand_driver parameters")
    for key in ("hand_port", "fsr_port"):
        if not isinstance(data.get(key), str) or not data[key]:
            raise FileFormatError(Path(path), key, "is missing or not a string",
                                  f"set {key} to the device (ls -l /dev/serial/by-id/)", "hand_driver parameters")
    return data


def _show_progress(line: str) -> None:
    """Echo the learner's per-rollout lines (its log has them after the logger's prefix)."""
    if "] rollout " in line or "aborted" in line:
        print("   " + line.split("]: ", 1)[-1], flush=True)


def force_scale(obj) -> float:
    """[N] the TIC cost's alpha_slip normalisation for the object (ObjectSpec): the same calibration the
    reactive node loads."""
    from tic_bringup.learning import learner_force_scale
    from tic_reactive.calibration import SlipCalibration

    return learner_force_scale(SlipCalibration.load(obj.slip_calibration_file))


def object_files(obj) -> dict:
    """Digests of the files that describe the object (ObjectSpec) to a trial: its object file and the
    slip calibration it names."""
    from tic_experiment.provenance import file_digest

    calibration = obj.slip_calibration_file
    return {f"slip_calibration/{calibration.name}": file_digest(calibration),
            f"object/{obj.path.name}": file_digest(obj.path)}


def trial_config(args, object_name: str, row: Row, seed: int, files: dict, code: str, libraries: dict) -> dict:
    """Everything that decides a trial's result (hashed into the JSON's config_hash)."""
    return {"backend": args.backend, "object": object_name, "strategy": row.strategy.value,
            "additions": list(row.additions), "seed": seed, "settings": settings_of(args),
            "files": files, "code": code, "libraries": libraries}


def settings_of(args) -> dict:
    settings = {"dt": args.dt, "horizon": args.horizon, "hold_time": args.hold_time,
                "max_rollouts": args.max_rollouts, "max_policy_iter": args.max_policy_iter}
    if args.backend == "inprocess":   # the graph has its own, real latency
        settings["camera_latency"] = args.camera_latency
    # the reflex's K and alpha_des only when set, so that Table I's hashes stay as they were
    settings.update({f"reflex_{k}": v for k, v in reflex_parameters(args).items()})
    if getattr(args, "hand_backend", None) is not None and args.hand_backend.real:
        settings["hand"] = "real"
        settings["hand_driver"] = dict(args.hand_backend.driver_parameters)
    # A sensitivity band's level (tic_experiment.band): only when given, so that Table I's hashes stay as they were.
    if getattr(args, "sim_scales", None):
        settings["sim_scales"] = dict(args.sim_scales)
    if getattr(args, "calibration_file", None):
        from tic_experiment.provenance import file_digest

        settings["calibration_file"] = str(args.calibration_file)
        settings["calibration_digest"] = file_digest(Path(args.calibration_file))
    return settings


def make_plan(args) -> list[TrialSpec]:
    from tic_experiment.provenance import code_version, config_hash, library_versions
    from tic_objects.objects import load_object

    code_version.cache_clear()  # the code as it is now, not when this (possibly long-lived) process first asked
    code, libraries = code_version().version, library_versions()
    base = args.seed_base if args.seed_base is not None else SEED_SETS[args.seed_set]
    seed_set = seed_set_name(args.seed_set, args.seed_base)
    plan = []
    for object_name in args.objects:
        files = object_files(load_object(object_name))  # once per object, not per trial
        for row in args.rows:
            for trial in range(args.first_trial, args.first_trial + args.trials):
                seed = plan_trial_seed(object_name, trial, base)
                config = trial_config(args, object_name, row, seed, files, code, libraries)
                plan.append(TrialSpec(object_name, row.name, row.strategy.value, row.additions, trial, seed, seed_set,
                                      args.backend, settings_of(args), code, config, config_hash(config),
                                      str(result_path(args.out, row, object_name, trial))))
    return plan


def check_existing(plan: list[TrialSpec]) -> tuple[list[TrialSpec], dict, list[str]]:
    """Split the plan into trials to run and results to reuse; name every JSON that is stale."""
    from tic_experiment.provenance import differences

    todo, reused, stale = [], {}, []
    for spec in plan:
        path = Path(spec.path)
        if not path.exists():
            todo.append(spec)
            continue
        try:
            data = read_document(path, "trial result")
            if not isinstance(data, dict):
                raise FileFormatError(path, "", f"is {type(data).__name__}, not a trial result", "rerun the trial",
                                      "trial result")
        except FileFormatError as error:
            stale.append(f"unreadable: {error}")
            todo.append(spec)
            continue
        if data.get("config_hash") == spec.config_hash and not data.get("error"):
            reused[spec.path] = data
            continue
        if data.get("config_hash") == spec.config_hash:
            todo.append(spec)  # same configuration, but the trial raised: worth another go
            continue
        if not data.get("config_hash"):
            why = "no provenance (written before configuration hashes)"
        else:
            why = "; ".join(differences(data.get("config", {}), spec.config)[:4]) or "a different configuration hash"
        stale.append(f"{path}: {why}")
        todo.append(spec)
    return todo, reused, stale


def _cores() -> int:
    """The cores this process may run on (a container or taskset may allow fewer than the machine has)."""
    return len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count() or 1


def parse_args(argv):
    p = argparse.ArgumentParser(prog="experiment", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--backend", choices=("graph", "inprocess"), default="graph")
    p.add_argument("--objects", nargs="+", choices=OBJECTS, default=list(OBJECTS))
    rows = p.add_mutually_exclusive_group()
    rows.add_argument("--rows", nargs="+", metavar="ROW", default=None,
                      help=f"Table I rows: strategy[+addition...] (default: {' '.join(DEFAULT_ROWS)})")
    rows.add_argument("--strategies", nargs="+", choices=[s.value for s in Strategy], default=None,
                      help="shorthand for --rows without additions")
    p.add_argument("--trials", type=int, default=50, help="trials per row and object (paper: 10; default 50)")
    p.add_argument("--first-trial", type=int, default=0)
    p.add_argument("--seed-set", choices=tuple(SEED_SETS), default="evaluation",
                   help="evaluation (the reported Table I) or tuning; disjoint seed ranges, see tic_experiment.plan")
    p.add_argument("--seed-base", type=int, default=None,
                   help="a custom seed base instead of the seed set's (seed = base + 100 * object index + trial)")
    p.add_argument("--max-rollouts", type=int, default=11, help="paper: 11")
    p.add_argument("--dt", type=float, default=RolloutSettings.dt)
    p.add_argument("--horizon", type=int, default=RolloutSettings.horizon)
    p.add_argument("--hold-time", type=float, default=RolloutSettings.hold_time, help="paper: 10 s")
    p.add_argument("--max-policy-iter", type=int, default=LearnerSettings.max_policy_iter,
                   help=f"L-BFGS-B iterations per policy update (default {LearnerSettings.max_policy_iter}, PILCO's)")
    p.add_argument("--camera-latency", type=float, default=GRAPH_CAMERA_LATENCY_S, metavar="S",
                   help="in-process backend: [s] age of the yaw each policy step acts on (default: the graph's "
                        f"measured median, {GRAPH_CAMERA_LATENCY_S} s; 0 = a frame at the step's boundary)")
    p.add_argument("--sim-scale", dest="sim_scales", nargs="+", metavar="FIELD=FACTOR", default=None,
                   help="inprocess: multiply simulator constants (SimParams fields) after each trial's randomisation, "
                        "e.g. friction_coefficient=0.75 (a sensitivity band's level; tic_experiment.band)")
    p.add_argument("--calibration-file", type=Path, default=None,
                   help="inprocess: the slip calibration (reflex and TIC cost) instead of the object file's, e.g. "
                        "one taken on the scaled simulator (tic_experiment.band)")
    p.add_argument("--gain", type=float, nargs="+", metavar="K", default=None,
                   help="the reflex's K of eq. (8): one value for all fingers or three (default: reactive_node's)")
    p.add_argument("--alpha-des", type=float, default=None, metavar="A",
                   help="the reflex's alpha_des of eq. (9), also the TIC cost's (default: the paper's 0.25)")
    p.add_argument("--hand", choices=("sim", "real"), default="sim",
                   help="graph backend: the simulator (sim_hand) or the rig (hand_driver; needs --hand-driver-config)")
    p.add_argument("--hand-driver-config", type=Path, default=None, metavar="YAML",
                   help="--hand real: hand_driver's parameters (ports, calibration; config/hand_driver.yaml)")
    p.add_argument("--camera-ns", default="camera", metavar="NS",
                   help="--hand real: the camera driver's namespace (NS/image_raw, NS/camera_info)")
    p.add_argument("--out", type=Path, default=Path("results/experiment"))
    p.add_argument("--no-record", dest="record", action="store_false", help="graph: do not record rollouts to MCAP")
    p.add_argument("--workers", type=int, default=_cores(),
                   help="inprocess: worker processes (default: the core count; 0 = in this process, for debugging)")
    p.add_argument("--dask-scheduler", metavar="ADDRESS", default=None,
                   help="inprocess: run the trials on a Dask cluster, e.g. tcp://10.0.0.5:8786")
    p.add_argument("--force-rerun", action="store_true",
                   help="run again (and overwrite) the trials whose JSON is from other code or configuration")
    p.add_argument("--report-only", action="store_true", help="run nothing; report the plan's existing results")
    p.add_argument("--update-readme", type=Path, metavar="README", default=None,
                   help="rewrite the generated Table I block in this README from the report")
    args = p.parse_args(argv)
    try:
        texts = args.rows or args.strategies or list(DEFAULT_ROWS)
        args.rows = list(dict.fromkeys(Row.parse(text) for text in texts))
    except ValueError as error:
        p.error(str(error))
    if (args.sim_scales or args.calibration_file) and args.backend != "inprocess":
        p.error("--sim-scale and --calibration-file need --backend inprocess")
    try:
        args.sim_scales = parse_scales(args.sim_scales or [])
    except ValueError as error:
        p.error(str(error))
    if args.calibration_file is not None and not args.calibration_file.is_file():
        p.error(f"--calibration-file {args.calibration_file}: no such file")
    if args.gain is not None and (len(args.gain) not in (1, 3) or not all(0.0 <= k <= 50.0 for k in args.gain)):
        p.error(f"--gain takes one K or three (thumb, index, middle), each in [0, 50]; got {args.gain}")
    if args.alpha_des is not None and not 0.0 < args.alpha_des < 1.0:
        p.error(f"--alpha-des must lie in (0, 1) (paper: 0.25); got {args.alpha_des}")
    if args.hand == "real":
        if args.backend != "graph":
            p.error("--hand real needs --backend graph (the rig runs in real time through the nodes)")
        if args.hand_driver_config is None:
            p.error("--hand real needs --hand-driver-config <yaml> (hand_driver's ports; docs/hardware.md step 10)")
        try:
            args.hand_backend = HandBackend(True, args.hand_driver_config, args.camera_ns)
        except FileFormatError as error:
            p.error(str(error))
    elif args.hand_driver_config is not None:
        p.error("--hand-driver-config is for --hand real")
    if args.trials < 1 or args.first_trial < 0:
        p.error(f"--trials must be >= 1 and --first-trial >= 0, got {args.trials} and {args.first_trial}")
    if args.workers < 0:
        p.error(f"--workers must be >= 0 (0 = in this process), got {args.workers}")
    if args.dask_scheduler and args.backend != "inprocess":
        p.error("--dask-scheduler needs --backend inprocess (graph trials run one at a time on this machine)")
    if args.dask_scheduler and not args.dask_scheduler.startswith(("tcp://", "tls://", "inproc://", "ws://", "wss://")):
        p.error(f"--dask-scheduler {args.dask_scheduler!r}: give the scheduler's address, e.g. tcp://127.0.0.1:8786")
    return args


def parse_scales(texts) -> dict:
    """["friction_coefficient=0.75", ...] -> {field: factor}, each field a SimParams number."""
    from dataclasses import fields

    from tic_hand_driver.hand_model import SimParams

    known = {f.name for f in fields(SimParams)} - {"name", "fsr"}
    scales = {}
    for text in texts:
        name, _, factor = text.partition("=")
        if name not in known:
            raise ValueError(f"--sim-scale {text!r}: {name!r} is not a SimParams field; choose from {sorted(known)}")
        try:
            value = float(factor)
        except ValueError:
            raise ValueError(f"--sim-scale {text!r}: the factor after '=' must be a number") from None
        if not (value > 0.0 and value < float("inf")):
            raise ValueError(f"--sim-scale {text!r}: the factor must be a finite number > 0")
        scales[name] = value
    return scales


def _clock(seconds: float) -> str:
    seconds = int(round(seconds))
    return f"{seconds // 3600}:{seconds // 60 % 60:02d}:{seconds % 60:02d}"


def _finished(spec: TrialSpec, data: dict) -> TrialResult:
    result = TrialResult.from_dict(dict(data))
    atomic_write(spec.path, result.to_json(), "trial result")   # a full disk leaves no partial trial JSON
    return result


def _run_graph(args, specs):
    from dataclasses import asdict

    from tic_experiment.distribute import error_result, stamp

    for spec in specs:
        started = time.monotonic()
        try:
            result = run_graph_trial(args, spec, args.out)
        except Exception as error:  # noqa: BLE001 - recorded as the trial's result; the run goes on
            result = error_result(spec, error, time.monotonic() - started)
        yield spec, asdict(stamp(result, spec))


def _other_results(folder: Path, planned: set[Path]) -> list[TrialResult]:
    """The trial JSONs in folder that this run did not plan; an unreadable one is named and left out
    of the report (the run's own results are reported either way)."""
    from tic_experiment.report import read_result, trial_json_paths

    others = []
    for path in trial_json_paths(folder):
        if path.resolve() in planned:
            continue
        try:
            others.append(read_result(path))
        except FileFormatError as error:
            print(f"report: {path} left out: {error}", file=sys.stderr)
    return others


@stops_cleanly("experiment")   # Ctrl-C / SIGTERM: the nodes are stopped, one line says what was kept
def main(argv=None) -> int:
    args = parse_args(sys.argv[1:] if argv is None else argv)
    try:
        return _main(args, argv)
    except (OutputError, FileFormatError) as error:   # an unwritable --out, a full disk, an unreadable file
        print(f"experiment: {error} (every trial JSON written before is kept; a rerun resumes)", file=sys.stderr)
        return 2


def _main(args, argv) -> int:
    check_writable_dir(args.out, "--out folder")   # before any trial: a read-only or full folder is refused now
    if args.update_readme:
        check_writable_file(args.update_readme, "--update-readme file")
    plan = make_plan(args)
    todo, reused, stale = check_existing(plan)
    if stale and not args.force_rerun and not args.report_only:
        shown = "\n  ".join(stale[:5]) + (f"\n  ... and {len(stale) - 5} more" if len(stale) > 5 else "")
        print(f"experiment: {len(stale)} trial JSON(s) in {args.out} are from other code or configuration:\n  {shown}\n"
              "Run them again with --force-rerun (overwrites them), or give another --out.", file=sys.stderr)
        return 2
    if args.report_only:
        todo = []
    if todo and todo[0].config["libraries"]["tic_pilco_kernel"] != "compiled":
        print("experiment: WARNING: tic_pilco's compiled moment-matching kernel is not built here (run "
              "scripts/setup.sh); these trials run on its numpy path, about 8x slower here and equal to the "
              "compiled kernel's only to round-off, which moves single trials: they are recorded as a configuration of "
              "their own (libraries.tic_pilco_kernel = numpy) and never mixed with compiled ones", file=sys.stderr,
              flush=True)
    print(f"experiment: {len(plan)} trials ({len(args.rows)} rows x {len(args.objects)} objects x {args.trials}), "
          f"seed set {plan[0].seed_set}; {len(reused)} done before, {len(todo)} to run", flush=True)
    results = {path: TrialResult.from_dict(dict(data)) for path, data in reused.items()}
    failures = sum(r.status == TrialStatus.ABORTED.value for r in results.values())
    if todo:
        # Round-robin over the cells (every row and object's trial 0, then trial 1, ...): the mean time
        # of the trials finished so far, and so the ETA, is then representative from the start.
        position = {spec.path: i for i, spec in enumerate(plan)}
        todo.sort(key=lambda spec: (spec.trial, position[spec.path]))
        if args.backend == "graph":
            stream = _run_graph(args, todo)
        elif args.dask_scheduler:
            from tic_experiment.distribute import run_dask

            stream = run_dask(todo, args.dask_scheduler)
        else:
            from tic_experiment.distribute import run_local

            stream = run_local(todo, args.workers)
        started = time.monotonic()
        for done, (spec, data) in enumerate(stream, 1):
            result = results[spec.path] = _finished(spec, data)
            elapsed = time.monotonic() - started
            eta = elapsed / done * (len(todo) - done)
            print(f"[{done}/{len(todo)}] {spec.name}: {result.status} after {len(result.rollouts)} rollouts "
                  f"({result.wall_seconds:.0f} s); elapsed {_clock(elapsed)}, ETA {_clock(eta)}", flush=True)
            if result.status == TrialStatus.ABORTED.value:
                failures += 1
                print(f"[{done}/{len(todo)}] {spec.name}: ABORTED: {result.error or 'see its log'}",
                      file=sys.stderr, flush=True)
    from tic_experiment.report import update_readme, write_report

    ordered = [results[spec.path] for spec in plan if spec.path in results]
    # The folder is the report's unit: trials of other rows already in --out stay in its report and
    # plots (a run of one row into docs/results rewrote REPORT.md for that row alone and deleted the
    # other rows' plots as stale).
    planned = {Path(path).resolve() for path in results}
    others = _other_results(args.out, planned)
    if others:
        print(f"report: also the {len(others)} trial JSONs of other rows or trials already in {args.out}")
    command = " ".join(["python -m tic_experiment.experiment", *(sys.argv[1:] if argv is None else argv)])
    report = write_report(ordered + others, args.out, args.max_rollouts, command=command)
    print(f"report: {report}")
    print(report.read_text().split("## Median")[0])
    if args.update_readme:
        update_readme(args.update_readme, report, ordered + others)
        print(f"README Table I block rewritten: {args.update_readme}")
    missing = len(plan) - len(ordered)
    if missing:
        # A planned trial without a current result either has no JSON at all or has one from other code or
        # configuration (reported above as one of the folder's other results, not as this plan's).
        absent = missing - len(stale)
        if stale:
            print(f"experiment: {len(stale)} planned trials have JSONs that are not this plan's (other code or "
                  f"configuration, or unreadable); rerun them with --force-rerun. The first:\n  {stale[0]}",
                  file=sys.stderr)
        if absent:
            print(f"experiment: {absent} planned trials have no result yet (--report-only runs nothing)",
                  file=sys.stderr)
    return 1 if failures or missing else 0


if __name__ == "__main__":
    sys.exit(main())
