"""transfer: the policy a trial ended with, run on its own simulator and on another object file's (fast)."""

import json
import shutil

import pytest

from tic_experiment import transfer


def _files(tmp_path):
    from tic_objects.objects import object_file

    src = object_file("cup")
    same = tmp_path / "same"
    same.mkdir()
    for name in ("cup.yaml", "slip_calibration_cup.yaml"):
        shutil.copy(src.parent / name, same / name)
    other = tmp_path / "other"
    shutil.copytree(same, other)
    text = (other / "cup.yaml").read_text()
    assert "  mass_kg: 0.30 " in text and "roll_gain_rad" not in text
    # a rolling gain of 4 rad per stroke against the file's 6 (hand_model's default): another hand's kinematics
    (other / "cup.yaml").write_text(text.replace("  mass_kg: 0.30 ", "  roll_gain_rad: 4.0\n  mass_kg: 0.30 "))
    return src, same / "cup.yaml", other / "cup.yaml"


def test_the_same_file_gives_the_same_outcomes_and_the_json_counts_every_rollout(tmp_path, capsys):
    """Run on a copy of the file it learned on, a policy meets the very hand it met at home: the outcome
    of every rollout is the same (the trial's hand is drawn from the seed, the grasps are repeatable)."""
    src, same, other = _files(tmp_path)
    out = tmp_path / "t.json"
    code = transfer.main(["--learned-on", str(src), "--run-on", str(same), "--trials", "2", "--rollouts", "2",
                          "--max-rollouts", "2", "--horizon", "6", "--max-policy-iter", "5", "--out", str(out)])
    assert code == 0
    data = json.loads(out.read_text())
    (row,) = data["rows"]
    assert row["trials"] == 2 and sum(row["own"].values()) == 4 and sum(row["other"].values()) == 4
    assert row["own"] == row["other"], row
    assert len(row["own_yaw_deg"]) == 4 and row["own_yaw_deg"] == row["other_yaw_deg"], row
    assert "| learned on |" in capsys.readouterr().out


def test_both_ways_learns_on_each_file_and_bad_files_are_named(tmp_path, capsys):
    src, same, other = _files(tmp_path)
    out = tmp_path / "t.json"
    assert transfer.main(["--learned-on", str(same), "--run-on", str(other), "--both-ways", "--trials", "1",
                          "--rollouts", "1", "--max-rollouts", "2", "--horizon", "6", "--max-policy-iter", "5",
                          "--out", str(out)]) == 0
    rows = json.loads(out.read_text())["rows"]
    assert [(r["learned_on"], r["run_on"]) for r in rows] == [(str(same), str(other)), (str(other), str(same))]
    # a hand that rolls less: the same policy does not end at the same yaw there
    assert all(r["own_yaw_deg"] != r["other_yaw_deg"] for r in rows), rows
    bad = tmp_path / "bad.yaml"
    bad.write_text("name: [1, 2\n")
    assert transfer.main(["--learned-on", str(bad), "--run-on", str(same)]) == 2
    assert str(bad) in capsys.readouterr().err
    with pytest.raises(SystemExit):
        transfer.main(["--learned-on", str(same), "--run-on", str(other), "--rollouts", "0"])
