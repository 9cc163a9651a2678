"""The reflex's K and alpha_des as run settings (experiment --gain / --alpha-des), and the graph backend on
the rig (--hand real): what each starts, what enters the configuration hash, and the errors (fast)."""

import numpy as np
import pytest
import yaml

from tic_experiment import experiment, sim_env
from tic_experiment.distribute import run_spec

ARGS = ["--backend", "inprocess", "--objects", "cup", "--trials", "1", "--max-rollouts", "1", "--horizon", "4",
        "--workers", "0", "--rows", "tic"]


def test_gain_and_alpha_des_enter_the_settings_only_when_given(tmp_path):
    plain = experiment.make_plan(experiment.parse_args(ARGS + ["--out", str(tmp_path)]))[0]
    tuned = experiment.make_plan(experiment.parse_args(
        ARGS + ["--out", str(tmp_path), "--gain", "1.5", "--alpha-des", "0.3"]))[0]
    assert not any(k.startswith("reflex_") for k in plain.settings)       # Table I's hashes stay as they were
    assert tuned.settings["reflex_gain"] == [1.5, 1.5, 1.5]
    assert tuned.settings["reflex_alpha_des"] == 0.3
    assert tuned.config_hash != plain.config_hash
    three = experiment.make_plan(experiment.parse_args(ARGS + ["--out", str(tmp_path), "--gain", "1", "2", "3"]))[0]
    assert three.settings["reflex_gain"] == [1.0, 2.0, 3.0]
    for bad in (["--gain", "1", "2"], ["--gain", "-1"], ["--alpha-des", "1.2"], ["--alpha-des", "0"]):
        with pytest.raises(SystemExit):
            experiment.parse_args(ARGS + bad)


def test_an_inprocess_trial_runs_the_reflex_and_the_cost_at_the_given_values(tmp_path, monkeypatch):
    """The spec's settings reach the simulated reflex (SlipLaw) and the learner's TIC cost, as they would
    reach reactive_node and the learner node in the graph."""
    seen = {}

    def capture(env, learner, strategy, settings, goal, **kwargs):
        seen["law"] = env.controller.config.law
        seen["learner"] = learner
        raise RuntimeError("captured")   # recorded as an aborted trial by run_spec, nothing else runs

    monkeypatch.setattr(sim_env, "run_trial", capture)
    spec = experiment.make_plan(experiment.parse_args(
        ARGS + ["--out", str(tmp_path), "--gain", "0.5", "1", "1.5", "--alpha-des", "0.35"]))[0]
    result = run_spec(spec)
    assert "captured" in result["error"]
    assert np.allclose(seen["law"].gain, (0.5, 1.0, 1.5))
    assert seen["law"].alpha_des == pytest.approx(0.35)
    assert seen["learner"].settings.alpha_des == pytest.approx(0.35)
    # and without the flags, reactive_node's defaults
    from tic_reactive.reactive_node import DEFAULT_GAIN
    from tic_reactive.slip_law import PAPER_ALPHA_DES

    run_spec(experiment.make_plan(experiment.parse_args(ARGS + ["--out", str(tmp_path / "d")]))[0])
    assert np.allclose(seen["law"].gain, DEFAULT_GAIN) and seen["law"].alpha_des == PAPER_ALPHA_DES
    assert seen["learner"].settings.alpha_des == PAPER_ALPHA_DES


class RecordingGraph:
    def __init__(self):
        self.started = {}

    def start(self, package, executable, name, parameters=None, remappings=None):
        self.started[executable] = (package, dict(parameters or {}), dict(remappings or {}))


def _driver_file(tmp_path, data):
    path = tmp_path / "hand_driver.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def test_the_rig_starts_hand_driver_the_camera_drivers_topics_and_judges_slip_by_vision(tmp_path):
    from tic_objects.objects import load_object

    config = _driver_file(tmp_path, {"hand_driver": {"ros__parameters": {
        "hand_port": "/dev/serial/by-id/usb-hand", "fsr_port": "/dev/serial/by-id/usb-fsr",
        "fsr_calibration_file": "/home/me/tic/fsr.yaml"}}})
    args = experiment.parse_args(["--backend", "graph", "--hand", "real", "--hand-driver-config", str(config),
                                  "--camera-ns", "/usb_cam", "--gain", "1.2", "--alpha-des", "0.3",
                                  "--objects", "cup", "--trials", "1", "--out", str(tmp_path / "out")])
    graph = RecordingGraph()
    experiment.start_rollout_nodes(graph, load_object("cup"), 7, True, tmp_path / "rec",
                                   reflex_parameters=experiment.reflex_parameters(args), hand=args.hand_backend)
    assert "sim_hand" not in graph.started
    assert graph.started["hand_driver"][1]["hand_port"] == "/dev/serial/by-id/usb-hand"
    assert graph.started["tracker"][2] == {"camera/image_raw": "/usb_cam/image_raw",
                                           "camera/camera_info": "/usb_cam/camera_info"}
    assert graph.started["rollout_executor"][1]["slip_source"] == "vision"     # no sim/truth on a rig
    assert graph.started["reactive_node"][1]["gain"] == [1.2, 1.2, 1.2]
    assert graph.started["reactive_node"][1]["alpha_des"] == 0.3
    plan = experiment.make_plan(args)
    assert plan[0].settings["hand"] == "real" and plan[0].settings["hand_driver"]["fsr_port"].endswith("usb-fsr")
    # the simulator, as before
    graph = RecordingGraph()
    experiment.start_rollout_nodes(graph, load_object("cup"), 7, True, tmp_path / "rec")
    assert graph.started["sim_hand"][1]["seed"] == 7 and graph.started["tracker"][2] == {}
    assert graph.started["rollout_executor"][1]["slip_source"] == "truth"
    assert "gain" not in graph.started["reactive_node"][1]


@pytest.mark.parametrize("content, field", [
    ({"hand_port": "/dev/ttyACM0"}, "fsr_port"),
    ({"hand_port": 3, "fsr_port": "/dev/ttyACM1"}, "hand_port"),
    ([1, 2], ""),
])
def test_a_bad_driver_file_names_the_file_and_the_field(tmp_path, capsys, content, field):
    config = _driver_file(tmp_path, content)
    with pytest.raises(SystemExit):
        experiment.parse_args(["--backend", "graph", "--hand", "real", "--hand-driver-config", str(config)])
    err = capsys.readouterr().err
    assert str(config) in err and field in err


def test_the_rig_needs_the_graph_and_a_driver_file(tmp_path, capsys):
    for argv, words in ((["--backend", "inprocess", "--hand", "real"], "--backend graph"),
                        (["--backend", "graph", "--hand", "real"], "--hand-driver-config"),
                        (["--backend", "graph", "--hand", "real", "--hand-driver-config", str(tmp_path / "none.yaml")],
                         "cannot be read"),
                        (["--hand-driver-config", str(tmp_path / "x.yaml")], "for --hand real")):
        with pytest.raises(SystemExit):
            experiment.parse_args(argv)
        assert words in capsys.readouterr().err
