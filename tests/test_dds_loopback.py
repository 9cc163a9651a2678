"""DDS stays on loopback by default (issue 14): a node started in the environment of
scripts/env.sh opens no socket on any other address, and two such processes still talk.

Before, the participant bound UDP on 0.0.0.0 and on the external interface even with
ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST (rmw_fastrtps adds its built-in UDP transport back for
LOCALHOST). The sockets are read from the node process itself (psutil, i.e. /proc/<pid>/fd and
/proc/net/*), after it has discovered its peer, so every socket DDS opens is open by then.
"""

import ipaddress
import json
import os
import subprocess
from pathlib import Path

import pytest

pytest.importorskip("rclpy")
psutil = pytest.importorskip("psutil")

pytestmark = pytest.mark.graph

ROOT = Path(__file__).resolve().parents[1]


def _env_sh(*command, scope=None):
    """Start `command` the way a user does after `source scripts/env.sh` in a fresh shell."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_AUTOMATIC_DISCOVERY_RANGE", "TIC_DDS_SCOPE")}
    if scope:
        env["TIC_DDS_SCOPE"] = scope
    script = f'source "{ROOT}/scripts/env.sh" && exec "$@"'
    return subprocess.Popen(["bash", "-c", script, "env.sh", *command], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def _executable(name):
    from tic_bringup.cli import resolve_executable

    return str(resolve_executable("tic_bringup", name))


def test_default_environment_opens_no_socket_beyond_loopback():
    echo = _env_sh(_executable("interface_echo"))
    try:
        probe = _env_sh(_executable("interface_probe"), "30")
        out, err = probe.communicate(timeout=90)
        assert probe.returncode == 0, f"the two loopback processes did not talk: {err[-1500:]}"
        assert json.loads(out.strip().splitlines()[-1])["service_success"] is True
        sockets = psutil.Process(echo.pid).net_connections(kind="inet")
    finally:
        echo.terminate()
        echo.communicate(timeout=30)
    assert sockets, "the node opened no socket at all: is DDS running over UDP?"
    outside = [s.laddr for s in sockets if not ipaddress.ip_address(s.laddr.ip).is_loopback]
    assert outside == [], f"sockets beyond loopback: {outside}"
    assert echo.returncode == 0


@pytest.mark.parametrize("scope, profile, discovery_range", [
    (None, "fastdds_large_data.xml", "SYSTEM_DEFAULT"),
    ("network", "fastdds_large_data_network.xml", "SUBNET"),
])
def test_env_sh_selects_the_profile_of_the_scope(scope, profile, discovery_range):
    shell = _env_sh("bash", "-c", 'echo "$FASTRTPS_DEFAULT_PROFILES_FILE $ROS_AUTOMATIC_DISCOVERY_RANGE"',
                    scope=scope)
    out, _ = shell.communicate(timeout=30)
    path, got_range = out.split()
    assert path.endswith("/src/tic_bringup/config/" + profile) and Path(path).is_file()
    assert got_range == discovery_range
