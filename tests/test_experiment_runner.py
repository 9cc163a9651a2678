"""The experiment runner's backends give the same trial JSONs: one worker process, two worker
processes, and a Dask cluster (a LocalCluster of two worker processes on loopback, started here).

Real in-process trials with tiny settings (2 rollouts of 6 steps, 1 s hold); on the evaluation seeds
used here one of the two trials per row ends in an error of the learner, so the comparison covers
the error path too. Only wall-clock fields may differ between runs.
"""

import json
import os

import pytest

from tic_experiment import experiment

TINY = ["--backend", "inprocess", "--rows", "visual", "tic", "--objects", "cup", "--trials", "2",
        "--max-rollouts", "2", "--horizon", "6", "--hold-time", "1", "--max-policy-iter", "3"]


def _trial_jsons(folder):
    out = {}
    for path in sorted(folder.glob("*_trial*.json")):
        data = json.loads(path.read_text())
        data.pop("wall_seconds")
        for rollout in data["rollouts"]:
            rollout.pop("update_seconds")  # the time the update took
        out[path.name] = data
    return out


@pytest.fixture(scope="module")
def serial(tmp_path_factory):
    out = tmp_path_factory.mktemp("serial")
    code = experiment.main([*TINY, "--workers", "1", "--out", str(out)])
    jsons = _trial_jsons(out)
    assert set(jsons) == {f"{row}_cup_trial0{i}.json" for row in ("visual", "tic") for i in (0, 1)}
    assert code == (1 if any(d["status"] == "aborted" for d in jsons.values()) else 0)
    assert any(d["rollouts"] for d in jsons.values()), "no trial ran a rollout: the comparison would be empty"
    return jsons


def test_two_workers_write_the_same_trials_as_one(serial, tmp_path, capsys):
    experiment.main([*TINY, "--workers", "2", "--out", str(tmp_path)])
    assert _trial_jsons(tmp_path) == serial
    lines = [line for line in capsys.readouterr().out.splitlines() if line.startswith("[")]
    progress = [line for line in lines if "ETA" in line]
    assert len(progress) == 4 and progress[-1].startswith("[4/4]") and "ETA 0:00:00" in progress[-1]


def test_a_dask_cluster_writes_the_same_trials(serial, tmp_path):
    from distributed import LocalCluster

    # The workers inherit this environment (the sourced workspace), as `dask worker` would on a machine.
    env = {k: os.environ[k] for k in ("PYTHONPATH",) if k in os.environ}
    with LocalCluster(n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1",
                      dashboard_address=None, env=env) as cluster:
        experiment.main([*TINY, "--dask-scheduler", cluster.scheduler_address, "--out", str(tmp_path)])
    assert _trial_jsons(tmp_path) == serial
