"""Outputs are checked before the work and written atomically (issue 23): the experiment's --out, a trial
JSON on a full disk, the report, fsr_calibrate --out and slip_calibration's folders (plain pytest)."""

import errno
import json
import os
from dataclasses import asdict
from types import SimpleNamespace

import pytest

from tic_bringup.trial import RolloutSummary, TrialResult
from tic_common.files import OutputError
from tic_experiment import experiment, report


def _no_space(fd):
    raise OSError(errno.ENOSPC, "No space left on device")


def _result():
    return TrialResult("e", "tic", "cup", 0, 1000, "learned", [RolloutSummary(1, "IN_GOAL", 0.1, 10.0, 3, 0.0, 0.0,
                                                                              "linear")])


def test_the_experiment_refuses_an_unusable_out_before_any_trial(tmp_path, capsys):
    (tmp_path / "a_file").write_text("x")
    code = experiment.main(["--out", str(tmp_path / "a_file" / "out"), "--rows", "tic", "--objects", "cup",
                            "--trials", "1"])
    err = capsys.readouterr().err
    assert code == 2 and "cannot write to the --out folder" in err and "a_file is a file, not a folder" in err, err
    assert "Traceback" not in err


def test_the_experiment_refuses_a_full_out_folder_before_any_trial(tmp_path, capsys, monkeypatch):
    monkeypatch.setattr("tic_common.files.os.fsync", _no_space)
    code = experiment.main(["--out", str(tmp_path / "out"), "--rows", "tic", "--objects", "cup", "--trials", "1"])
    err = capsys.readouterr().err
    assert code == 2 and f"cannot write to the --out folder {tmp_path / 'out'}: No space left on device" in err, err
    assert list((tmp_path / "out").iterdir()) == []


def test_a_trial_json_that_cannot_be_written_leaves_no_partial_file(tmp_path, monkeypatch):
    path = tmp_path / "tic_cup_trial00.json"
    spec = SimpleNamespace(path=str(path))          # _finished needs the spec's path only
    monkeypatch.setattr("tic_common.files.os.fsync", _no_space)
    with pytest.raises(OutputError, match=f"cannot write the trial result {path}: No space left on device; free"):
        experiment._finished(spec, asdict(_result()))
    assert list(tmp_path.iterdir()) == []                 # not the 0-byte trial JSON of issue 23


def test_the_report_command_says_what_it_cannot_write(tmp_path, capsys, monkeypatch):
    (tmp_path / "tic_cup_trial00.json").write_text(_result().to_json())
    monkeypatch.setattr("tic_common.files.os.fsync", _no_space)
    assert report.main([str(tmp_path)]) == 2
    err = capsys.readouterr().err
    assert "No space left on device" in err and str(tmp_path) in err, err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["tic_cup_trial00.json"]


def test_fsr_calibrate_checks_out_before_reading_and_writes_nothing_partial(tmp_path, capsys, monkeypatch):
    from tic_hand_driver import fsr_calibrate

    readings = tmp_path / "r.csv"
    readings.write_text("f0_n,f1_n,f2_n,c0,c1,c2\n" + "".join(f"{f},{f},{f},{c},{c},{c}\n" for f, c in
                                                             ((0.5, 200), (1.0, 300), (2.0, 420), (5.0, 600))))
    (tmp_path / "a_file").write_text("x")
    assert fsr_calibrate.main(["--from-csv", str(readings), "--out", str(tmp_path / "a_file" / "fsr.yaml")]) == 1
    assert "a_file is a file, not a folder" in capsys.readouterr().err
    monkeypatch.setattr("tic_common.files.os.fsync", _no_space)
    assert fsr_calibrate.main(["--from-csv", str(readings), "--out", str(tmp_path / "fsr.yaml")]) == 1
    assert "No space left on device" in capsys.readouterr().err
    assert sorted(p.name for p in tmp_path.iterdir()) == ["a_file", "r.csv"]


@pytest.mark.parametrize("content, fragment", [
    (b"\x80\x81binary", "is not UTF-8 text"),
    (b"f0_n,f1_n,f2_n,c0,c1,c2\n1,1,1,200,200\n", "line 2, column c2 = None is not a finite number"),
    (b"f0_n,f1_n,f2_n,c0,c1,c2\n1,1,1e999,200,200,200\n", "line 2, column f2_n = '1e999' is not a finite"),
])
def test_fsr_calibrate_bad_readings_are_named(tmp_path, capsys, content, fragment):
    from tic_hand_driver import fsr_calibrate

    readings = tmp_path / "r.csv"
    readings.write_bytes(content)
    assert fsr_calibrate.main(["--from-csv", str(readings), "--out", str(tmp_path / "fsr.yaml")]) == 1
    err = capsys.readouterr().err
    assert fragment in err and str(readings) in err, err


def test_slip_calibration_checks_its_folders_first(tmp_path, capsys):
    from tic_experiment import slip_calibration

    (tmp_path / "a_file").write_text("x")
    assert slip_calibration.main(["--object", "cup", "--samples", "2", "--out-dir", str(tmp_path / "a_file")]) == 2
    assert "cannot write to the --out-dir" in capsys.readouterr().err


def test_atomic_writes_keep_the_file_mode_readable(tmp_path):
    path = report.write_report([_result()], tmp_path)
    assert path.read_text().startswith("# Experiment report") and os.stat(path).st_mode & 0o044


def test_the_learner_checks_output_at_start_and_loses_no_result_on_a_full_disk(ros_context, tmp_path, monkeypatch):
    pytest.importorskip("rclpy")
    from rclpy.parameter import Parameter

    from tic_bringup.learner_node import LearnerNode

    (tmp_path / "a_file").write_text("x")
    with pytest.raises(ValueError, match=r"parameter output=.*a_file/trial.json' is invalid: cannot write"):
        LearnerNode(context=ros_context.context,
                    parameter_overrides=[Parameter("output", value=str(tmp_path / "a_file" / "trial.json"))])
    path = tmp_path / "out" / "trial.json"
    node = ros_context.add(LearnerNode(context=ros_context.context,
                                       parameter_overrides=[Parameter("output", value=str(path))]))
    node.result = _result()
    logged = []
    monkeypatch.setattr(node, "get_logger", lambda: SimpleNamespace(info=logged.append, error=logged.append))
    monkeypatch.setattr("tic_common.files.os.fsync", _no_space)
    node.write_result()
    assert node.failed and not path.exists() and list(path.parent.iterdir()) == []
    assert f"cannot write the trial result {path}: No space left on device" in logged[-1]
    recovered = TrialResult.from_dict(json.loads(logged[-1].split("not lost: ", 1)[1]))
    assert recovered.to_json() == _result().to_json()          # the whole result, from the log line
    monkeypatch.undo()
    node.failed = False
    node.write_result()
    assert TrialResult.from_dict(json.loads(path.read_text())).to_json() == _result().to_json() and not node.failed
