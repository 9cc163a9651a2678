"""Bring-up step 4 of docs/hardware.md as a user runs it without hardware, three processes: the
emulated hand and FSR board (scripts/emulate_hardware.py), hand_driver with the guide's parameters
on the two paths it prints, and `watch`, which must see hand/state OK and the emulated forces back
on tactile. Ctrl-C to each then ends it with exit 0, and the emulator removes its device paths."""

import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = [pytest.mark.graph]

ROOT = Path(__file__).resolve().parents[1]


def _start(command, log):
    return subprocess.Popen(command, stdout=log, stderr=subprocess.STDOUT, cwd=ROOT, env=dict(os.environ),
                            start_new_session=True)


def _stop(process, timeout=15.0):
    if process.poll() is None:
        process.send_signal(signal.SIGINT)
    try:
        return process.wait(timeout=timeout)
    except subprocess.TimeoutExpired:
        process.kill()
        process.wait()
        return None


def test_driver_brought_up_on_the_emulators_as_the_guide_says(tmp_path):
    devices = tmp_path / "dev"
    emulator_log = open(tmp_path / "emulator.log", "w")  # noqa: SIM115 - the child's
    emulator = _start([sys.executable, str(ROOT / "scripts" / "emulate_hardware.py"), "--dir", str(devices),
                       "--force", "2.0", "0.5", "1.2"], emulator_log)
    driver = None
    try:
        deadline = time.monotonic() + 30.0
        while time.monotonic() < deadline and "Ctrl-C stops" not in (tmp_path / "emulator.log").read_text():
            assert emulator.poll() is None, (tmp_path / "emulator.log").read_text()
            time.sleep(0.1)
        text = (tmp_path / "emulator.log").read_text()
        command = re.search(r"^  (\./tic run tic_hand_driver hand_driver .*)$", text, re.M)
        assert command, text
        assert (devices / "ttyHAND").is_symlink() and (devices / "ttyFSR").is_symlink()
        driver_log = open(tmp_path / "driver.log", "w")  # noqa: SIM115
        driver = _start(command.group(1).split(), driver_log)
        # the hand-shake (demo off, research on) and the first lines: seconds, longer under load
        watch, out = None, ""
        for _ in range(6):
            watch = subprocess.run([str(ROOT / "tic"), "run", "tic_bringup", "watch", "hand/state", "tactile",
                                    "--seconds", "3"], cwd=ROOT, capture_output=True, text=True, timeout=60)
            out = watch.stdout + watch.stderr
            if watch.returncode == 0:
                break
            assert driver.poll() is None, (tmp_path / "driver.log").read_text()
        assert watch.returncode == 0, out + (tmp_path / "driver.log").read_text()
        assert "hand/state:" in out and "status OK" in out, out
        assert "force [2.00, 0.50, 1.20] N" in out, out   # the typical curve both ways: the forces come back
        rate = float(re.search(r"tactile: \d+ messages, ([\d.]+) Hz", out).group(1))
        assert rate > 100.0, out                          # the board's 200 Hz, less what a loaded host loses
    finally:
        driver_code = _stop(driver) if driver is not None else None
        emulator_code = _stop(emulator)
    assert driver_code == 0, (tmp_path / "driver.log").read_text()
    assert emulator_code == 0, (tmp_path / "emulator.log").read_text()
    assert "emulators stopped" in (tmp_path / "emulator.log").read_text()
    assert not (devices / "ttyHAND").exists() and not (devices / "ttyFSR").exists()


def test_emulator_refuses_an_impossible_force_and_an_unwritable_folder(tmp_path):
    bad = subprocess.run([sys.executable, str(ROOT / "scripts" / "emulate_hardware.py"), "--force", "1", "-2", "1"],
                         capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "--force" in bad.stderr and "0-20 N" in bad.stderr, bad.stderr
    blocker = tmp_path / "a_file"
    blocker.write_text("")
    bad = subprocess.run([sys.executable, str(ROOT / "scripts" / "emulate_hardware.py"), "--dir",
                          str(blocker / "dev")], capture_output=True, text=True, timeout=60)
    assert bad.returncode == 2 and "cannot create the device paths" in bad.stderr, bad.stderr
