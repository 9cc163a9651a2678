"""Every node process answers bad input with one line and exit 1, never a traceback (issue 14).

Whole-process tier: each executable is started as `ros2 run` would start it, with a malformed
--params-file (rcl refuses it in rclpy.init), a parameter of the wrong type, or a calibration
file with a wrongly typed field. The processes of one test run side by side, so the module takes
a few seconds rather than one start-up per case.
"""

import subprocess

import pytest

pytest.importorskip("rclpy")

from tic_bringup.cli import resolve_executable  # noqa: E402

pytestmark = pytest.mark.graph

NODES = {   # executable: (package, a parameter of the wrong type)
    "sim_hand": ("tic_hand_driver", "seed:=many"),
    "hand_driver": ("tic_hand_driver", "command_period:=soon"),
    "tracker": ("tic_tracker", "cylinder_radius:=wide"),
    "reactive_node": ("tic_reactive", "gain:=strong"),
    "rollout_executor": ("tic_bringup", "stream_timeout:=long"),
    "learner": ("tic_bringup", "dt:=short"),
}


def _run_all(commands: dict) -> dict:
    procs = {key: subprocess.Popen(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
             for key, cmd in commands.items()}
    results = {}
    for key, proc in procs.items():
        try:
            out, err = proc.communicate(timeout=60)
        except subprocess.TimeoutExpired:
            proc.kill()
            out, err = proc.communicate()
        results[key] = (proc.returncode, out, err)
    return results


def _assert_one_line(results, must_name):
    for key, (code, _out, err) in results.items():
        lines = [line for line in err.splitlines() if line.strip()]
        errors = [line for line in lines if " error: " in line]
        assert code == 1, f"{key}: exit {code}\n{err[-1500:]}"
        assert "Traceback" not in err, f"{key}:\n{err[-1500:]}"
        assert len(errors) == 1 and must_name(key) in errors[0], f"{key}:\n{err[-1500:]}"


def _command(name, *ros_args):
    package, _ = NODES[name]
    return [str(resolve_executable(package, name)), "--ros-args", *ros_args]


def test_a_malformed_params_file_is_one_line_naming_the_file(tmp_path):
    bad = tmp_path / "broken_params.yaml"
    bad.write_text("node:\n  ros__parameters:\n    value: [1.0, 2.0\n")
    results = _run_all({name: _command(name, "--params-file", str(bad)) for name in NODES})
    _assert_one_line(results, lambda key: "broken_params.yaml")


def test_a_parameter_of_the_wrong_type_is_one_line_naming_it():
    results = _run_all({name: _command(name, "-p", NODES[name][1]) for name in NODES})
    _assert_one_line(results, lambda key: NODES[key][1].split(":=")[0])


def test_wrongly_typed_calibration_fields_are_one_line_naming_file_and_field(tmp_path):
    import yaml

    from tic_hand_driver.fsr_calibration import FsrCalibration
    from tic_reactive.calibration import SlipCalibration

    fsr = tmp_path / "fsr_cal.yaml"
    FsrCalibration.default().to_yaml(fsr)
    doc = yaml.safe_load(fsr.read_text())
    doc["fsr_calibration"]["format_version"] = [1]
    fsr.write_text(yaml.safe_dump(doc))
    slip = SlipCalibration.default().save(tmp_path / "slip_cal.yaml")
    doc = yaml.safe_load(slip.read_text())
    doc["force_scale"] = "abc"
    slip.write_text(yaml.safe_dump(doc))
    results = _run_all({
        "hand_driver": _command("hand_driver", "-p", f"fsr_calibration_file:={fsr}", "-p",
                                f"hand_port:={tmp_path / 'h'}", "-p", f"fsr_port:={tmp_path / 'f'}"),
        "reactive_node": _command("reactive_node", "-p", f"calibration_file:={slip}"),
    })
    names = {"hand_driver": "'format_version' = [1]", "reactive_node": "'force_scale' = 'abc'"}
    _assert_one_line(results, lambda key: names[key])
    for key, file in (("hand_driver", "fsr_cal.yaml"), ("reactive_node", "slip_cal.yaml")):
        assert file in results[key][2]
