# Source this file to use the project's ROS 2 Jazzy (wheels in .venv) and the built workspace:
#   source scripts/env.sh
# With --no-workspace only the venv's ROS is set up (used by setup.sh before the first build).
# On an apt install of Jazzy you do not need this file: source /opt/ros/jazzy/setup.bash and
# ros2_ws/install/setup.bash instead.
_tic_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
_tic_venv="${TIC_VENV:-$_tic_root/.venv}"
export VIRTUAL_ENV="$_tic_venv"
case ":$PATH:" in *":$_tic_venv/bin:"*) ;; *) export PATH="$_tic_venv/bin:$PATH" ;; esac
# The wheels install their ament index and CMake configs under the venv's prefix.
case ":${AMENT_PREFIX_PATH:-}:" in *":$_tic_venv:"*) ;; *) export AMENT_PREFIX_PATH="$_tic_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}" ;; esac
case ":${CMAKE_PREFIX_PATH:-}:" in *":$_tic_venv:"*) ;; *) export CMAKE_PREFIX_PATH="$_tic_venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}" ;; esac
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# One BLAS thread per process: the graph runs several processes on few cores, and the small matrix
# work of the GP and the nodes is slower with threads competing (measured 15 s vs 53 s for the GP tests).
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
# Larger shared-memory segments and socket buffers for 0.9 MB camera frames at 30 Hz: with Fast DDS's
# built-in transports frames (and messages next to them) are lost under load (bench/bench_recording.py).
# DDS scope: TIC_DDS_SCOPE=loopback (default) keeps every socket on 127.0.0.1 (the profile's interface
# allow-list and unicast discovery); ROS_AUTOMATIC_DISCOVERY_RANGE is then SYSTEM_DEFAULT because with
# LOCALHOST rmw_fastrtps puts its built-in UDP transport back, which binds 0.0.0.0 and the external
# interface (measured, tests/test_dds_loopback.py). TIC_DDS_SCOPE=network: two machines on one LAN
# (docs/hardware.md). A FASTRTPS_DEFAULT_PROFILES_FILE of your own is kept.
_tic_config="$_tic_root/src/tic_bringup/config"
case "${TIC_DDS_SCOPE:-loopback}" in
    loopback) _tic_profile="$_tic_config/fastdds_large_data.xml"; _tic_range=SYSTEM_DEFAULT ;;
    network) _tic_profile="$_tic_config/fastdds_large_data_network.xml"; _tic_range=SUBNET ;;
    *) echo "env.sh: TIC_DDS_SCOPE='${TIC_DDS_SCOPE}' is not allowed: loopback (default) or network" >&2
       _tic_profile="$_tic_config/fastdds_large_data.xml"; _tic_range=SYSTEM_DEFAULT ;;
esac
case "${FASTRTPS_DEFAULT_PROFILES_FILE:-}" in
    ""|*/tic_bringup/config/fastdds_large_data*.xml)
        export FASTRTPS_DEFAULT_PROFILES_FILE="$_tic_profile"
        export ROS_AUTOMATIC_DISCOVERY_RANGE="$_tic_range" ;;
    *) export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}" ;;
esac
if [[ "${1:-}" != "--no-workspace" && -f "$_tic_root/ros2_ws/install/setup.bash" ]]; then
    # colcon's setup scripts are not written for 'set -u'
    _tic_nounset=0; [[ $- == *u* ]] && _tic_nounset=1 && set +u
    # shellcheck disable=SC1091
    COLCON_CURRENT_PREFIX="$_tic_root/ros2_ws/install" source "$_tic_root/ros2_ws/install/setup.bash"
    [[ $_tic_nounset == 1 ]] && set -u
fi
unset _tic_root _tic_venv _tic_nounset _tic_config _tic_profile _tic_range
