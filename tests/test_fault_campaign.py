"""The fault campaign's fast subset (scripts/fault_campaign.py --cases fast) as a test.

Each case runs hand_driver against the emulated firmware and FSR board (or the reactive law
directly) and checks its own verdict: nothing malformed published or written, no handler
traceback, OK again within 1 s of valid data, impossible forces and stale stamps held.
"""

import importlib.util
import sys
from pathlib import Path

import pytest

pytest.importorskip("rclpy")

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[1]


def _campaign():
    spec = importlib.util.spec_from_file_location("tic_fault_campaign", ROOT / "scripts" / "fault_campaign.py")
    module = importlib.util.module_from_spec(spec)
    sys.modules[spec.name] = module              # its dataclasses look their module up there
    spec.loader.exec_module(module)
    return module


CAMPAIGN = _campaign()
FAST = [name for name, case in CAMPAIGN.CASES.items() if case[3]]


@pytest.mark.parametrize("case", FAST)
def test_fault_case(case, tmp_path):
    import os

    (result,) = CAMPAIGN.run([case], tmp_path, int(os.environ["ROS_DOMAIN_ID"]), out=lambda line: None)
    assert result.ok, f"{case}: {result.behaviour}"
