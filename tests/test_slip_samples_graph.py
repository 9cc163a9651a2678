"""Whole-graph tier: the slip calibration on the rig's path (issue 22's bring-up, step 6), on sim_hand.

sim_hand, tracker, reactive_node and rollout_executor run as separate processes, the executor judging
slip by vision as on a rig; `slip_samples` (tic_experiment) runs as one more, as a person would start
it. Each recording is labelled from what a rig measures (the tracker's height and the tactile stream),
and the labels are checked against the simulator's truth recorded beside them (sim/truth: the true slip
and the drop), which the labeller never reads.
"""

import numpy as np
import pytest

pytestmark = [pytest.mark.graph, pytest.mark.slow]

SAMPLES, SETTLE, OBSERVE, SEED = 4, 1.5, 3.0, 2


def test_slip_samples_runs_through_the_graph_and_its_labels_match_the_truth(tmp_path):
    from tic_bringup.launch import Graph
    from tic_experiment.experiment import start_rollout_nodes
    from tic_experiment.slip_calibration import LabelRules
    from tic_experiment.slip_calibration_rig import VisionRules, label_recording
    from tic_hand_driver.hand_model import params_from_object
    from tic_objects.objects import load_object
    from tic_reactive.slip_law import GraspClass
    from tic_recording.bag_reader import read_bag
    from tic_recording.mcap_writer import START_METADATA_NAME

    record_dir = tmp_path / "recordings"
    lines = []
    with Graph(tmp_path / "logs") as graph:
        # slip by vision, as on a rig; its limit past the drop, so that each recording holds the whole fall
        start_rollout_nodes(graph, "cup", 3, True, record_dir, {"slip_source": "vision", "slip_displacement": 0.03},
                            randomise=False)
        node = graph.start("tic_experiment", "slip_samples", "slip_samples", {
            "object": "cup", "samples": SAMPLES, "seed": SEED, "settle_s": SETTLE, "observe_s": OBSERVE,
            "timeout": 60.0})
        code = graph.wait(node, timeout=240.0, on_line=lines.append)
    log = "\n".join(lines)
    assert code == 0, log
    assert f"slip_samples done: {SAMPLES} recordings" in log, log
    files = sorted(record_dir.glob("slip_samples_cup_trial02_rollout*.mcap"))
    assert len(files) == SAMPLES, [f.name for f in files]
    rules = LabelRules(settle_s=SETTLE, observe_s=OBSERVE)
    params = params_from_object(load_object("cup"))
    commands = []
    for path in files:
        bag = read_bag(path)
        start = bag.metadata[START_METADATA_NAME]
        assert start["rollout_settings"]["reactive_enabled"] is False        # the paper: reflex off
        commands.append(start["slip_sample"]["command"])
        sample = label_recording(path, params, rules)
        # the same rules on the true slip (sim/truth): a fall is the slide passing drop_slide_m
        truth = bag["sim/truth"]
        slip, dropped = truth.array("slip_displacement"), truth.array("dropped").astype(bool)
        sent = bag["policy/command"]
        moved = np.flatnonzero(np.all(np.abs(sent.array("stroke") - sample.command) < 1e-9, axis=1))
        motion_end = sent.stamp[moved[0]] + SETTLE
        fell = truth.stamp[(slip > VisionRules().drop_slide_m) | dropped]
        if len(fell) and fell[0] - motion_end <= rules.quick_fall_s:
            expected = GraspClass.SLIPPED
        elif len(fell) or slip[-1] > rules.creep_limit_m:
            expected = GraspClass.NOT_FIRMLY_HELD
        else:
            expected = GraspClass.FIRMLY_HELD
        assert sample.label == expected, (path.name, sample, float(slip[-1]), len(fell))
        lower, upper = (np.asarray(start["slip_sample"][k]) for k in ("lower", "upper"))
        assert np.all(sample.command >= lower - 1e-9) and np.all(sample.command <= upper + 1e-9)
        assert np.all(np.isfinite(sample.force))
    assert len({tuple(c) for c in commands}) == SAMPLES                    # a new random command each time
    # bad files are named and left out, never labelled: a cut file and a missing one
    from tic_experiment.slip_calibration_rig import label_recordings

    cut = tmp_path / "cut.mcap"
    cut.write_bytes(files[0].read_bytes()[: files[0].stat().st_size // 2])
    samples, rejected = label_recordings([files[0], cut, tmp_path / "none.mcap"], params, rules,
                                         report=lambda line: None)
    assert len(samples) == 1 and len(rejected) == 2, rejected
    assert str(cut) in rejected[0] and "none.mcap" in rejected[1], rejected
