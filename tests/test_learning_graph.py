"""Whole-graph tier: a short TIC trial through the full node graph, as `make demo` runs it.

sim_hand, tracker, reactive_node, rollout_executor and learner run as separate processes started
by the experiment runner; the test checks the trial result, that every rollout was recorded to
MCAP and opens in two independent readers, and that the recorded commands stay in the grasp
bounds the hand registered.
"""

import json
import os
import subprocess
import sys

import numpy as np
import pytest

pytestmark = [pytest.mark.graph, pytest.mark.slow]


def test_short_tic_trial_through_the_graph(tmp_path):
    from tic_bringup.cli import resolve_executable

    out = tmp_path / "exp"
    command = [str(resolve_executable("tic_experiment", "experiment")), "--backend", "graph", "--strategies", "tic",
               "--objects", "cup", "--trials", "1", "--max-rollouts", "2", "--horizon", "6", "--hold-time", "1",
               "--max-policy-iter", "5", "--out", str(out)]
    run = subprocess.run(command, capture_output=True, text=True, timeout=400, env=dict(os.environ))
    sys.stdout.write(run.stdout[-3000:])
    assert run.returncode == 0, f"experiment failed:\n{run.stdout[-2000:]}\n{run.stderr[-2000:]}"
    assert "Traceback" not in run.stderr
    result = json.loads((out / "tic_cup_trial00.json").read_text())
    assert result["status"] in ("learned", "not learned", "slipped")
    rollouts = result["rollouts"]
    # The paper's protocol: the first rollout is the randomly initialised linear policy, sent as one.
    assert 1 <= len(rollouts) <= 2 and rollouts[0]["policy_type"] == "linear" and rollouts[0]["update_seconds"] == 0
    if len(rollouts) == 2:
        assert rollouts[1]["policy_type"] == "linear" and rollouts[1]["update_seconds"] > 0
    for r in rollouts:
        assert 0.0 <= r["cost"] <= 1.0 and -120.0 < r["final_yaw_deg"] < 120.0
    assert "| cup | TIC | 1 |" in (out / "REPORT.md").read_text()
    assert (out / "costs_cup_tic.png").stat().st_size > 1000

    from rosbags.highlevel import AnyReader

    from tic_recording.bag_reader import read_bag
    from tic_recording.mcap_check import check_mcap
    from tic_recording.mcap_writer import END_METADATA_NAME, START_METADATA_NAME

    recordings = sorted((out / "recordings").glob("tic_cup_trial00_rollout*.mcap"))
    assert len(recordings) == len(rollouts)
    for path, summary in zip(recordings, rollouts, strict=True):
        # Strictly valid (order included), every message accounted for, the outcome after the judge.
        assert check_mcap(path) == [], path.name
        metadata = read_bag(path).metadata
        start, end = metadata[START_METADATA_NAME], metadata[END_METADATA_NAME]
        assert end["unaccounted"] == 0 and end["outcome"] == summary["outcome"], end
        assert start["policy"]["state_names"] and start["rollout_settings"]["hold_time"] == 1.0
        assert set(start["goal"]) == {"goal_yaw", "goal_tolerance"} and start["seed"] == result["seed"]
        assert start["commit"]
        assert path.stat().st_size < 5 * 1024 * 1024  # a default rollout recording is 5 MB or less
        bag = read_bag(path)
        assert bag.complete, bag.problem
        assert len(bag["tactile"]) > 50 and len(bag["hand/command"]) > 50 and len(bag["object/state"]) > 5
        # The hand never freezes mid-rollout: with a multi-threaded executor sim_hand stopped publishing
        # for 0.7-2.9 s in every rollout on this VM; single-threaded, the longest gap was 0.08-0.22 s.
        gaps = np.diff(np.asarray(bag["tactile"].log_time_ns, dtype=float)) * 1e-9
        assert gaps.max() < 0.5, f"tactile silent for {gaps.max():.2f} s in {path.name}"
        lower = np.array(bag["hand/grasp_bounds"].array("lower")[-1])
        upper = np.array(bag["hand/grasp_bounds"].array("upper")[-1])
        commands = bag["hand/command"].array("stroke")
        assert np.all(commands >= lower - 1e-9) and np.all(commands <= upper + 1e-9)
        with AnyReader([path]) as reader:
            n = sum(1 for _ in reader.messages(connections=[c for c in reader.connections if c.topic == "/tactile"]))
        assert n == len(bag["tactile"])
        from mcap.reader import make_reader
        from mcap_ros2.decoder import DecoderFactory

        with open(path, "rb") as stream:
            decoded = [m.force for _, _, _, m in make_reader(stream, decoder_factories=[DecoderFactory()])
                       .iter_decoded_messages(topics=["/tactile"])]
        np.testing.assert_allclose(np.array(decoded, dtype=float), bag["tactile"].array("force"))
