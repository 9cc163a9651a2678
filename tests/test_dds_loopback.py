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


def _env_sh(*command, scope=None, then=""):
    """Start `command` the way a user does after `source scripts/env.sh` in a fresh shell (`then`: a
    command the user types after sourcing it)."""
    env = {k: v for k, v in os.environ.items()
           if k not in ("FASTRTPS_DEFAULT_PROFILES_FILE", "ROS_AUTOMATIC_DISCOVERY_RANGE", "TIC_DDS_SCOPE")}
    if scope:
        env["TIC_DDS_SCOPE"] = scope
    script = f'source "{ROOT}/scripts/env.sh" && {then + " && " if then else ""}exec "$@"'
    return subprocess.Popen(["bash", "-c", script, "env.sh", *command], stdout=subprocess.PIPE,
                            stderr=subprocess.PIPE, text=True, env=env)


def _executable(name):
    from tic_bringup.cli import resolve_executable

    return str(resolve_executable("tic_bringup", name))


def _sockets_of_a_talking_node(then=""):
    """The sockets of a node (interface_echo) that has answered a peer, both started as `_env_sh` does."""
    echo = _env_sh(_executable("interface_echo"), then=then)
    try:
        probe = _env_sh(_executable("interface_probe"), "30", then=then)
        out, err = probe.communicate(timeout=90)
        assert probe.returncode == 0, f"the two processes did not talk: {err[-1500:]}"
        assert json.loads(out.strip().splitlines()[-1])["service_success"] is True
        sockets = psutil.Process(echo.pid).net_connections(kind="inet")
    finally:
        echo.terminate()
        echo.communicate(timeout=30)
    assert sockets, "the node opened no socket at all: is DDS running over UDP?"
    assert echo.returncode == 0
    return [s.laddr for s in sockets if not ipaddress.ip_address(s.laddr.ip).is_loopback]


def test_default_environment_opens_no_socket_beyond_loopback():
    outside = _sockets_of_a_talking_node()
    assert outside == [], f"sockets beyond loopback: {outside}"


def test_localhost_discovery_range_exported_after_env_sh_binds_beyond_loopback_as_the_readme_warns():
    # README ("To use the workspace in a shell") and env.sh tell the user not to export it: with
    # LOCALHOST rmw_fastrtps adds its built-in UDP transport back. If this ever stops being true,
    # the warning (and env.sh's SYSTEM_DEFAULT) can go.
    outside = _sockets_of_a_talking_node(then="export ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST")
    assert outside, "LOCALHOST after env.sh kept every socket on loopback: the README's warning is out of date"
    assert any(str(a.ip) == "0.0.0.0" for a in outside), outside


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
