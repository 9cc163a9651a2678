"""Whole-graph tier: the identification's excitation protocol through the graph (issue 22, deliverable 3).

sim_hand, tracker, reactive_node and rollout_executor run as separate processes (started as the
experiment starts them for a trial); `excite_graph` (tic_sysid) runs as one more, as a person would
start it. The test checks what a user of `identify` relies on: one MCAP file per rollout, written
by the executor's recorder; the policy command recorded is the schedule's (recomputed here from the
seed and the grasp bounds the file holds, with excitation.py's own functions: row k at step k, in
order, none left out or added); the reflex was on and acted; and identify's reader takes each file
without refusing it.
"""

import numpy as np
import pytest

pytestmark = [pytest.mark.graph, pytest.mark.slow]

ROLLOUTS, DURATION, DT, HOLD_TIME, SEED = 2, 3.0, 0.05, 0.5, 4


def run_lengths(rows: np.ndarray) -> np.ndarray:
    """rows with consecutive repeats collapsed (a held command is republished at 50 Hz)."""
    keep = np.ones(len(rows), dtype=bool)
    keep[1:] = np.any(rows[1:] != rows[:-1], axis=1)
    return rows[keep]


def test_excitation_runs_through_the_graph_and_identify_reads_its_recordings(tmp_path):
    from tic_bringup.launch import Graph
    from tic_experiment.experiment import start_rollout_nodes
    from tic_recording.bag_reader import read_bag
    from tic_recording.mcap_writer import END_METADATA_NAME, START_METADATA_NAME
    from tic_sysid.excitation import ExcitationSettings, excitation_policy
    from tic_sysid.graph_excitation import rollout_seed
    from tic_sysid.recordings import load_recording

    record_dir = tmp_path / "recordings"
    lines = []
    with Graph(tmp_path / "logs") as graph:
        start_rollout_nodes(graph, "cup", 3, True, record_dir, {"slip_displacement": 0.015})
        excite = graph.start("tic_sysid", "excite_graph", "excite_graph", {
            "object": "cup", "rollouts": ROLLOUTS, "seed": SEED, "duration": DURATION, "dt": DT,
            "hold_time": HOLD_TIME, "timeout": 60.0})
        code = graph.wait(excite, timeout=150.0, on_line=lines.append)
    log = "\n".join(lines)
    assert code == 0, log
    progress = [line for line in lines if "]: rollout " in line]
    assert len(progress) == ROLLOUTS and all("ABORTED" not in line for line in progress), log
    assert all(f"{round(DURATION / DT)}/{round(DURATION / DT)} steps" in line or "SLIPPED" in line
               for line in progress), log
    assert "excitation done: 2 recordings" in log, log

    files = sorted(record_dir.glob("excitation_cup_trial04_rollout*.mcap"))
    assert [f.name for f in files] == [f"excitation_cup_trial04_rollout{i:02d}.mcap" for i in range(ROLLOUTS)]
    settings = ExcitationSettings(duration_s=DURATION)
    for index, path in enumerate(files):
        bag = read_bag(path)
        assert bag.complete, bag.problem
        start, end = bag.metadata[START_METADATA_NAME], bag.metadata[END_METADATA_NAME]
        assert start["object"] == "cup" and start["protocol"] == "tic_sysid.excitation"
        assert start["rollout_settings"]["reactive_enabled"] is True
        assert start["rollout_settings"]["horizon"] == round(DURATION / DT)
        assert end["aborted"] is False, end

        # The schedule from the file's own grasp bounds and the rollout's seed (the oracle: excitation.py,
        # not the graph): what the executor was sent, and what it published step by step.
        bounds = bag["hand/grasp_bounds"]
        lower, upper, hold = (np.asarray(bounds.array(key)[-1], dtype=float) for key in ("lower", "upper", "hold"))
        expected = excitation_policy(rollout_seed(SEED, index), hold, lower, upper, DT, settings).commands
        assert expected.shape == (round(DURATION / DT), 3)
        np.testing.assert_array_equal(np.asarray(start["policy"]["theta"]).reshape(-1, 3), expected)
        sent = bag["policy/command"].array("stroke")
        steps = len(expected) if not end["slipped"] else None   # a slip ends the schedule early
        recorded = run_lengths(sent)
        wanted = run_lengths(expected[:steps])
        if steps is None:   # only a prefix of the schedule ran
            wanted = wanted[:len(recorded)]
        np.testing.assert_array_equal(recorded, wanted)
        # and in time: each new command was published at its step's time (k dt after the first), by the
        # messages' own stamps (the executor's clock at publication; the recorder's log time adds its delivery,
        # 0.1 s late at times under the suite's load). The executor's step clock is absolute (a late step does
        # not shift the later ones), but it is not a real-time thread: under the suite's load one step was
        # 0.27 s late by log time (session 17's CI; its stalls of 0.05-0.14 s at load 15 are in
        # docs/reactive.md), and in a CI run the first steps ran 0.14 s late by stamp and caught up by the last
        # (0.015 s). So every change is held to a bound that a stall explains, and the last one, which the
        # absolute clock has caught up, to a tighter one: a wrong or drifting step clock fails it.
        changes = np.flatnonzero(np.any(expected[1:] != expected[:-1], axis=1)) + 1
        times = bag["policy/command"].stamp
        seen_changes = np.flatnonzero(np.any(sent[1:] != sent[:-1], axis=1)) + 1
        k = min(len(changes), len(seen_changes))      # a slip ends the schedule early
        if k:
            lateness = (times[seen_changes[:k]] - times[0]) - changes[:k] * DT
            assert np.all(np.abs(lateness) < 0.5), lateness
            assert abs(float(lateness[-1])) < 0.25, lateness

        # The reflex was on and added its part: hand/command = u_p + u_r differs from u_p
        reactive = bag["reactive/state"]
        assert reactive.array("active").astype(bool).mean() > 0.9
        assert np.abs(reactive.array("u_reactive")).max() > 1e-3

        recording = load_recording(path)   # identify's reader: raises RecordingRejected with the reason
        assert recording.object_name == "cup"
        assert recording.duration > DURATION - 0.5 and len(recording.yaw) > 30


def test_excitation_without_a_graph_names_the_missing_node(tmp_path):
    """No hand running: one line naming the service and the nodes behind it, exit 1, no traceback."""
    import subprocess

    from tic_bringup.cli import resolve_executable

    done = subprocess.run([str(resolve_executable("tic_sysid", "excite_graph")), "--ros-args", "-p", "timeout:=2.0",
                           "-p", "rollouts:=1"], capture_output=True, text=True, timeout=60)
    output = done.stdout + done.stderr
    assert done.returncode == 1 and "Traceback" not in output, output
    errors = [line for line in output.splitlines() if "ERROR" in line or "error" in line]
    assert len(errors) == 1, output
    assert "hand/reset_grasp not available: is sim_hand or hand_driver running?" in errors[0], output


def test_a_bad_parameter_is_one_line():
    import subprocess

    from tic_bringup.cli import resolve_executable

    done = subprocess.run([str(resolve_executable("tic_sysid", "excite_graph")), "--ros-args", "-p", "dt:=0.5"],
                          capture_output=True, text=True, timeout=60)
    output = done.stdout + done.stderr
    assert done.returncode == 1 and "Traceback" not in output, output
    assert "parameter dt=0.5 is invalid" in output, output
