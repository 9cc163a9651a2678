"""Running in-process trials: in worker processes on this machine, or on a Dask cluster.

Both backends submit the same function, `run_spec(TrialSpec) -> dict` (a TrialResult as a dict),
and yield results as trials finish. A trial's result depends only on its spec: every worker is a
fresh process (multiprocessing "spawn"; Dask's nanny also starts fresh processes) with one BLAS
thread, so a run with N workers writes the same JSONs as a run with one (tests/test_experiment_runner.py).

Why Dask's distributed scheduler rather than Ray: it is a pure-Python, pip-installable scheduler
whose workers are plain processes started with `dask worker tcp://host:8786` wherever the
workspace is sourced, it needs nothing but the TCP port, and `Client.submit` + `as_completed` is all
this runner needs. Ray brings its own object store, a dashboard, a raylet per node and large binary
wheels for the same use; its strengths (actors, GPU scheduling, shared-memory arrays) are not needed
by independent one-minute trials that return a few kB of JSON.
"""

from __future__ import annotations

import contextlib
import multiprocessing
import os
import time
import traceback
from collections.abc import Iterable, Iterator
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict
from types import SimpleNamespace

from tic_bringup.outcome import TrialStatus
from tic_bringup.trial import TrialResult
from tic_experiment.plan import TrialSpec

# One BLAS/OpenMP thread per worker: N workers on N cores do not oversubscribe them, and a result
# does not depend on how many threads a reduction was split over.
SINGLE_THREAD_ENV = {"OMP_NUM_THREADS": "1", "OPENBLAS_NUM_THREADS": "1", "MKL_NUM_THREADS": "1"}


def run_spec(spec: TrialSpec) -> dict:
    """Run one trial from its spec; any exception becomes the trial's "aborted" result with the
    message, so one trial never stops an experiment."""
    from tic_experiment.provenance import code_version, differences, library_versions

    started = time.monotonic()
    mine = code_version()
    try:
        if mine.version != spec.code_version:
            raise RuntimeError(f"this worker runs code {mine.version} ({mine.commit}), the experiment was planned "
                               f"with {spec.code_version}: update the worker's checkout and rebuild")
        # The planner recorded its own libraries in spec.config; a worker elsewhere (a Dask node, another
        # environment) that runs other ones would write a JSON claiming the planner's. Refuse instead.
        planned = spec.config.get("libraries")
        if planned is not None:
            changed = differences(planned, library_versions())
            if changed:
                raise RuntimeError(f"this worker's libraries differ from the plan's ({'; '.join(changed)}): run it "
                                   "in the planner's environment (scripts/setup.sh compiles tic_pilco's kernel)")
        if spec.backend != "inprocess":
            raise ValueError(f"run_spec runs the inprocess backend, not {spec.backend!r}")
        from tic_bringup.rollout import Strategy
        from tic_experiment.sim_env import run_inprocess_trial

        args = SimpleNamespace(**spec.settings, additions=tuple(spec.additions))
        result = run_inprocess_trial(args, spec.object_name, Strategy(spec.strategy), spec.trial, spec.seed)
    except Exception as error:  # noqa: BLE001 - recorded in the result, never lost
        result = error_result(spec, error, time.monotonic() - started)
    return asdict(stamp(result, spec, mine))


def error_result(spec: TrialSpec, error: BaseException, wall_seconds: float = 0.0) -> TrialResult:
    frames = traceback.extract_tb(error.__traceback__)
    where = f" (at {frames[-1].filename}:{frames[-1].lineno})" if frames else ""
    return TrialResult(f"{spec.row}_{spec.object_name}", spec.strategy, spec.object_name, spec.trial, spec.seed,
                       TrialStatus.ABORTED.value, wall_seconds=wall_seconds,
                       error=f"{type(error).__name__}: {error}{where}")


def stamp(result: TrialResult, spec: TrialSpec, version=None) -> TrialResult:
    """Write the trial's provenance into its result."""
    from tic_experiment.provenance import code_version

    version = version or code_version()
    result.experiment = f"{spec.row}_{spec.object_name}"
    result.additions = list(spec.additions)
    result.seed_set = spec.seed_set
    result.commit, result.commit_sha, result.dirty = version.commit, version.sha, version.dirty
    result.code_version = version.version
    result.config, result.config_hash = spec.config, spec.config_hash
    result.tic_version = tic_version()
    return result


def tic_version() -> str:
    try:
        from importlib.metadata import version

        return version("tic_bringup")
    except Exception:  # noqa: BLE001 - not installed as a distribution: the source tree is still identified
        return "unknown"


@contextlib.contextmanager
def _environment(values: dict):
    saved = {key: os.environ.get(key) for key in values}
    os.environ.update(values)
    try:
        yield
    finally:
        for key, value in saved.items():
            if value is None:
                os.environ.pop(key, None)
            else:
                os.environ[key] = value


def run_local(specs: Iterable[TrialSpec], workers: int) -> Iterator[tuple[TrialSpec, dict]]:
    """Trials over `workers` spawned processes (workers = 0: in this process, for debugging)."""
    specs = list(specs)
    if workers == 0:
        for spec in specs:
            yield spec, run_spec(spec)
        return
    # Spawned children read the environment when they start; the pool starts them on first submit.
    with _environment(SINGLE_THREAD_ENV):
        pool = ProcessPoolExecutor(max_workers=max(1, min(workers, len(specs))),
                                   mp_context=multiprocessing.get_context("spawn"))
        try:
            futures = {pool.submit(run_spec, spec): spec for spec in specs}
            for future in as_completed(futures):
                spec = futures[future]
                try:
                    yield spec, future.result()
                except Exception as error:  # noqa: BLE001 - a worker died (killed, out of memory): that trial's result
                    yield spec, asdict(stamp(error_result(spec, error), spec))
        finally:
            # Ctrl-C or a failing caller: trials not started yet are dropped instead of run to the end.
            pool.shutdown(wait=True, cancel_futures=True)


def run_dask(specs: Iterable[TrialSpec], scheduler: str) -> Iterator[tuple[TrialSpec, dict]]:
    """Trials on a Dask distributed cluster (`dask scheduler` + `dask worker <address>` on each machine,
    each with the workspace sourced and the same code)."""
    from distributed import Client
    from distributed import as_completed as dask_completed

    specs = list(specs)
    with Client(scheduler, timeout="60s") as client:  # a loaded scheduler machine can be slow to answer
        # pure=False: a trial is never deduplicated or cached by the scheduler; retries=0: a failure is
        # recorded, not hidden by a silent rerun.
        futures = {client.submit(run_spec, spec, key=f"tic-trial-{spec.name}-{spec.config_hash}", pure=False): spec
                   for spec in specs}
        for future in dask_completed(futures):
            spec = futures[future]
            try:
                yield spec, future.result()
            except Exception as error:  # noqa: BLE001 - a worker lost mid-trial: that trial's result
                yield spec, asdict(stamp(error_result(spec, error), spec))
