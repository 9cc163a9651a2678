"""The experiment's plan, seeds, provenance and resume rules, with a stand-in trial (fast)."""

import json
import os
import subprocess
from dataclasses import replace

import pytest

from tic_bringup.rollout import Strategy
from tic_bringup.trial import RolloutSummary, TrialResult
from tic_experiment import experiment, plan, provenance
from tic_experiment.distribute import run_spec
from tic_experiment.plan import OBJECTS, SEED_SETS, Row, trial_seed
from tic_experiment.report import README_BEGIN, README_END

ARGS = ["--backend", "inprocess", "--objects", "cup", "--trials", "3", "--max-rollouts", "2", "--horizon", "6",
        "--workers", "0"]


def test_rows_parse_and_name(monkeypatch):
    monkeypatch.setattr(plan, "known_additions", lambda: None)
    row = Row.parse("visual+slew_limit+no_Er_cost")
    assert row.strategy is Strategy.VISUAL_RL and row.additions == ("no_Er_cost", "slew_limit")
    assert row.name == "visual+no_Er_cost+slew_limit" and Row.parse(row.name) == row
    assert Row.parse("tic") == Row.of(Strategy.TIC) and Row.parse("tic").name == "tic"
    with pytest.raises(ValueError, match="unknown strategy 'tics'.*visual, visuo_tactile, tic"):
        Row.parse("tics+slew_limit")
    with pytest.raises(ValueError, match="'slew-limit' is not a name"):
        Row.parse("tic+slew-limit")
    with pytest.raises(ValueError, match="named twice"):
        Row.parse("tic+a+a")
    monkeypatch.setattr(plan, "known_additions", lambda: ("slew_limit",))
    with pytest.raises(ValueError, match="unknown addition 'paper_fdes'; known: slew_limit"):
        Row.parse("tic+paper_fdes")


def test_seed_sets_are_disjoint_and_the_same_for_every_row():
    sets = {name: {trial_seed(o, t, base) for o in OBJECTS for t in range(plan.OBJECT_STRIDE)}
            for name, base in SEED_SETS.items()}
    assert not sets["tuning"] & sets["evaluation"]
    assert all(len(s) == len(OBJECTS) * plan.OBJECT_STRIDE for s in sets.values())
    seen_before = set(range(1000, 1110)) | set(range(3000, 3110))  # the seeds used before issue 13
    assert not (sets["evaluation"] | sets["tuning"]) & seen_before
    with pytest.raises(ValueError, match="trial index 100 outside"):
        trial_seed("cup", 100, 0)
    assert experiment.trial_seed("bottle", Strategy.TIC, 3, 5000) == 5103  # the layout the benchmarks use
    specs = experiment.make_plan(experiment.parse_args(["--rows", "visual", "tic", "tic+slew_limit", "--trials", "4"]))
    seeds = {}
    for spec in specs:
        seeds.setdefault((spec.object_name, spec.trial), set()).add(spec.seed)
        assert spec.seed_set == "evaluation"
    assert all(len(s) == 1 for s in seeds.values()) and len(seeds) == 8
    assert len({s.pop() for s in seeds.values()}) == 8  # and a different object or trial, a different seed
    assert len({spec.config_hash for spec in specs}) == len(specs)


def _fake_trial(calls, fail_trial=None):
    def run(args, object_name, strategy, trial, seed):
        calls.append((strategy.value, tuple(args.additions), trial))
        if trial == fail_trial:
            raise RuntimeError("boom")
        rollout = RolloutSummary(1, "IN_GOAL", 0.1, 70.0, 0, 0.0, 0.0, "random")
        return TrialResult("x", strategy.value, object_name, trial, seed, "learned", [rollout], wall_seconds=0.5)
    return run


def test_errors_are_recorded_and_resume_reuses_only_matching_results(tmp_path, monkeypatch, capsys):
    import tic_experiment.sim_env as sim_env

    monkeypatch.setattr(plan, "known_additions", lambda: None)
    calls = []
    monkeypatch.setattr(sim_env, "run_inprocess_trial", _fake_trial(calls, fail_trial=1))
    args = [*ARGS, "--rows", "tic", "visual+slew_limit", "--out", str(tmp_path)]
    assert experiment.main(args) == 1  # one trial per row failed; the others ran
    assert sorted(calls) == sorted([(s, a, t) for s, a in (("tic", ()), ("visual", ("slew_limit",))) for t in range(3)])
    failed = json.loads((tmp_path / "tic_cup_trial01.json").read_text())
    assert failed["status"] == "aborted" and failed["error"].startswith("RuntimeError: boom (at ")
    good = json.loads((tmp_path / "visual+slew_limit_cup_trial02.json").read_text())
    assert good["status"] == "learned" and good["additions"] == ["slew_limit"] and good["seed_set"] == "evaluation"
    assert good["config"]["settings"]["horizon"] == 6 and good["code_version"] == provenance.code_version().version
    assert good["config_hash"] == provenance.config_hash(good["config"]) and good["commit"]
    assert good["config"]["files"] and all(len(digest) == 16 for digest in good["config"]["files"].values())
    assert "ABORTED: RuntimeError: boom" in capsys.readouterr().err

    calls.clear()  # the same plan again: only the trials that raised run again
    assert experiment.main(args) == 1 and sorted(calls) == [("tic", (), 1), ("visual", ("slew_limit",), 1)]

    calls.clear()  # another configuration: refused, nothing runs, the difference is named
    assert experiment.main([*args, "--horizon", "7"]) == 2 and calls == []
    err = capsys.readouterr().err
    assert "6 trial JSON(s)" in err and "settings.horizon: 6 -> 7" in err and "--force-rerun" in err
    monkeypatch.setattr(sim_env, "run_inprocess_trial", _fake_trial(calls))
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{README_BEGIN}\nold\n{README_END}\n")
    assert experiment.main([*args, "--horizon", "7", "--force-rerun", "--update-readme", str(readme)]) == 0
    assert len(calls) == 6
    assert json.loads((tmp_path / "tic_cup_trial00.json").read_text())["config"]["settings"]["horizon"] == 7
    block = readme.read_text()
    assert "| cup | TIC | 3 | 3/3 = 100%" in block and "| cup | Visual RL + slew_limit | 3 | 3/3 = 100%" in block
    assert "seed set evaluation; 3 trials per cell" in block and "old" not in block


def test_a_json_without_provenance_is_refused(tmp_path, monkeypatch, capsys):
    old = TrialResult("tic_cup", "tic", "cup", 0, 1000, "learned")
    (tmp_path / "tic_cup_trial00.json").write_text(old.to_json())
    assert experiment.main([*ARGS, "--rows", "tic", "--out", str(tmp_path)]) == 2
    assert "tic_cup_trial00.json: no provenance" in capsys.readouterr().err


def test_a_worker_with_other_code_refuses(tmp_path):
    spec = experiment.make_plan(experiment.parse_args([*ARGS, "--rows", "tic", "--out", str(tmp_path)]))[0]
    result = run_spec(replace(spec, code_version="tree:0000"))
    assert result["status"] == "aborted" and "this worker runs code" in result["error"] and result["rollouts"] == []


def test_a_worker_with_other_libraries_refuses(tmp_path):
    """A worker whose libraries differ from the planner's (here the plan recorded the other kernel) writes an
    aborted result naming the field, not a JSON that claims the plan's libraries."""
    from tic_experiment.provenance import library_versions

    spec = experiment.make_plan(experiment.parse_args([*ARGS, "--rows", "tic", "--out", str(tmp_path)]))[0]
    assert spec.config["libraries"] == library_versions()
    other = {"compiled": "numpy", "numpy": "compiled"}[library_versions()["tic_pilco_kernel"]]
    changed = dict(spec.config, libraries=dict(spec.config["libraries"], tic_pilco_kernel=other))
    result = run_spec(replace(spec, config=changed))
    assert result["status"] == "aborted" and result["rollouts"] == []
    assert f"tic_pilco_kernel: '{other}' ->" in result["error"] and "planner's environment" in result["error"]


def test_report_only_tells_stale_results_from_missing_ones(tmp_path, monkeypatch, capsys):
    import tic_experiment.sim_env as sim_env

    monkeypatch.setattr(sim_env, "run_inprocess_trial", _fake_trial([]))
    args = [*ARGS, "--rows", "tic", "--out", str(tmp_path)]
    assert experiment.main(args) == 0                      # 3 trials, written
    (tmp_path / "tic_cup_trial02.json").unlink()           # one missing
    capsys.readouterr()
    assert experiment.main([*args, "--horizon", "7", "--report-only"]) == 1
    err = capsys.readouterr().err
    assert "2 planned trials have JSONs that are not this plan's" in err and "settings.horizon: 6 -> 7" in err
    assert "1 planned trials have no result yet" in err


@pytest.mark.parametrize("argv, message", [
    (["--rows", "tik"], "unknown strategy 'tik'"),
    (["--rows", "tic", "--strategies", "tic"], "not allowed with argument"),
    (["--dask-scheduler", "tcp://127.0.0.1:1"], "needs --backend inprocess"),
    (["--backend", "inprocess", "--dask-scheduler", "127.0.0.1:8786"], "give the scheduler's address"),
    (["--workers", "-1"], "--workers must be >= 0"),
])
def test_bad_arguments_are_named(argv, message, capsys):
    with pytest.raises(SystemExit) as stop:
        experiment.parse_args(argv)
    assert stop.value.code == 2 and message in capsys.readouterr().err


def _git(repo, *args):
    subprocess.run(["git", "-C", str(repo), *args], check=True, capture_output=True)


def test_code_version_follows_the_code_not_the_commit(tmp_path, monkeypatch):
    repo = tmp_path / "repo"
    (repo / "src" / "pkg" / "pkg").mkdir(parents=True)
    (repo / "src" / "pkg" / "pkg" / "a.py").write_text("x = 1\n")
    (repo / "docs").mkdir()
    _git(repo, "init", "-q")
    _git(repo, "add", ".")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "one")
    monkeypatch.setattr(provenance, "SRC", repo / "src")
    version = provenance.code_version.__wrapped__
    clean = version()
    assert not clean.dirty and clean.version.startswith("tree:") and "+diff" not in clean.version
    (repo / "docs" / "results.md").write_text("results\n")  # committing results does not change the code
    _git(repo, "add", ".")
    _git(repo, "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "results")
    after = version()
    assert after.version == clean.version and after.sha != clean.sha
    (repo / "docs" / "results.md").write_text("results, being written\n")  # an uncommitted result is not the code
    written = version()
    assert not written.dirty and not written.commit.endswith("-dirty") and written.version == clean.version
    (repo / "src" / "pkg" / "pkg" / "a.py").write_text("x = 2\n")  # an edit below src/ does
    edited = version()
    assert edited.dirty and edited.version.startswith(clean.version + "+diff:") and edited.commit.endswith("-dirty")
    (repo / "src" / "pkg" / "pkg" / "b.py").write_text("y = 1\n")  # and so does a new file
    assert version().version != edited.version


def test_differences_are_named():
    old = {"seed": 1, "settings": {"horizon": 6, "dt": 0.25}, "files": {"a": "1"}}
    new = {"seed": 1, "settings": {"horizon": 7, "dt": 0.25}, "files": {"a": "2", "b": "3"}}
    assert provenance.differences(old, new) == ["files.a: '1' -> '2'", "files.b: '<missing>' -> '3'",
                                                "settings.horizon: 6 -> 7"]
    assert provenance.config_hash(old) == provenance.config_hash(dict(reversed(list(old.items()))))
    assert provenance.config_hash(old) != provenance.config_hash(new)


def test_the_moment_matching_kernel_is_part_of_a_trials_configuration(tmp_path, monkeypatch):
    """The numpy path and the compiled kernel agree to round-off only, which moves single trials: a plan on one
    never resumes from JSONs written on the other (libraries.tic_pilco_kernel enters the hash)."""
    from tic_pilco import native_kernel

    monkeypatch.setattr(native_kernel, "available", lambda: True)   # as where setup.sh compiled the library
    monkeypatch.delenv("TIC_PILCO_BACKEND", raising=False)
    compiled = experiment.make_plan(experiment.parse_args(ARGS + ["--out", str(tmp_path)]))
    monkeypatch.setenv("TIC_PILCO_BACKEND", "numpy")
    numpy_path = experiment.make_plan(experiment.parse_args(ARGS + ["--out", str(tmp_path)]))
    assert compiled[0].config["libraries"]["tic_pilco_kernel"] == "compiled"
    assert numpy_path[0].config["libraries"]["tic_pilco_kernel"] == "numpy"
    assert compiled[0].config_hash != numpy_path[0].config_hash
    assert provenance.differences(compiled[0].config, numpy_path[0].config) == [
        "libraries.tic_pilco_kernel: 'compiled' -> 'numpy'",
        f"libraries.tic_pilco_kernel_isa: {native_kernel.build_isa()!r} -> 'none'"]


CPUINFO = "processor\t: 0\nvendor_id\t: AuthenticAMD\nflags\t\t: fpu sse2 {}\nbogomips\t: 4000\n"


@pytest.mark.parametrize("flags, level", [
    ("ssse3 sse4_1 sse4_2 popcnt avx avx2 fma bmi2 avx512f avx512dq avx512bw avx512vl", "x86-64-v4"),
    ("ssse3 sse4_1 sse4_2 popcnt avx avx2 fma bmi2 avx512f", "x86-64-v3"),   # AVX-512 F alone is not v4
    ("ssse3 sse4_1 sse4_2 popcnt avx", "x86-64-v2"),
    ("ssse3", "x86-64")])
def test_the_cpus_isa_level_is_read_from_its_flags(flags, level):
    assert provenance.cpu_isa_level(CPUINFO.format(flags)) == level


def test_the_kernel_records_the_isa_it_was_built_for():
    """setup.sh builds the library for this CPU's level: what the compiler's macros say it was built for
    (read from the library) equals what /proc/cpuinfo says the CPU is, and both enter a trial's config."""
    from tic_pilco import native_kernel

    if not native_kernel.available():
        pytest.skip("the compiled kernel is not built (scripts/setup.sh)")
    if os.environ.get("TIC_NATIVE_MARCH"):
        pytest.skip("TIC_NATIVE_MARCH overrides the build's level")
    libraries = provenance.library_versions()
    assert libraries["tic_pilco_kernel_isa"] == native_kernel.build_isa() == provenance.cpu_isa_level()
    assert libraries["cpu_isa"] == provenance.cpu_isa_level()


def test_the_in_process_trials_see_the_graphs_camera_latency_by_default(monkeypatch):
    # Table I ran in-process with a frame at each step's boundary while the graph's yaw is 94 ms old:
    # now the graph's measured latency is the default, recorded in each trial's settings and hash
    from tic_bringup.rollout import GRAPH_CAMERA_LATENCY_S
    from tic_experiment import sim_env

    one = [*ARGS, "--trials", "1", "--rows", "tic"]
    default, = experiment.make_plan(experiment.parse_args(one))
    none, = experiment.make_plan(experiment.parse_args([*one, "--camera-latency", "0"]))
    assert default.settings["camera_latency"] == GRAPH_CAMERA_LATENCY_S == 0.094
    assert none.settings["camera_latency"] == 0.0 and none.config_hash != default.config_hash
    graph, = experiment.make_plan(experiment.parse_args([*one, "--backend", "graph"]))
    assert "camera_latency" not in graph.settings       # the graph has its own, real latency

    seen = {}

    class Env:
        def __init__(self, object_name, seed, config=None, calibration=None):
            seen["latency"] = config.camera_latency
            raise RuntimeError("stop here")

    monkeypatch.setattr(sim_env, "InProcessHandEnv", Env)
    args = experiment.parse_args([*ARGS, "--trials", "1"])
    with pytest.raises(RuntimeError, match="stop here"):
        sim_env.run_inprocess_trial(args, "cup", Strategy.TIC, 0, 1)
    assert seen["latency"] == GRAPH_CAMERA_LATENCY_S


def test_a_run_of_one_row_keeps_the_other_rows_of_its_folder_in_the_report(tmp_path, monkeypatch):
    import tic_experiment.sim_env as sim_env

    monkeypatch.setattr(plan, "known_additions", lambda: None)
    calls = []
    monkeypatch.setattr(sim_env, "run_inprocess_trial", _fake_trial(calls))
    assert experiment.main([*ARGS, "--rows", "tic", "--out", str(tmp_path)]) == 0
    plots_of_tic = sorted(p.name for p in tmp_path.glob("cost*_tic.png"))
    assert plots_of_tic, "the first run drew its row's cost plots"
    # A second run of another row into the same folder (docs/results, the best row beside Table I).
    assert experiment.main([*ARGS, "--rows", "visual", "--out", str(tmp_path)]) == 0
    report = (tmp_path / "REPORT.md").read_text()
    assert "| cup | TIC | 3 |" in report and "| cup | Visual RL | 3 |" in report
    assert sorted(p.name for p in tmp_path.glob("cost*_tic.png")) == plots_of_tic    # not deleted as stale
    (tmp_path / "tic_cup_trial02.json").write_text("{not json")                      # an unreadable one
    assert experiment.main([*ARGS, "--rows", "visual", "--out", str(tmp_path)]) == 0
    report = (tmp_path / "REPORT.md").read_text()
    assert "| cup | TIC | 2 |" in report and "| cup | Visual RL | 3 |" in report


def test_an_interrupted_run_ends_with_one_line_and_the_interrupt_code(tmp_path, monkeypatch, capsys):
    import tic_experiment.sim_env as sim_env

    monkeypatch.setattr(plan, "known_additions", lambda: None)

    def interrupted(*_args):
        raise KeyboardInterrupt

    monkeypatch.setattr(sim_env, "run_inprocess_trial", interrupted)
    assert experiment.main([*ARGS, "--rows", "tic", "--out", str(tmp_path)]) == 130
    err = capsys.readouterr().err
    assert "experiment: interrupted by Ctrl-C (SIGINT)" in err and "Traceback" not in err
