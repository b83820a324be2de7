# Enter the project environment: `source scripts/env.sh` (bash or zsh).
# Sets up nothing by itself (run ./scripts/setup.sh first, or any script that does it for you);
# makes the venv's ROS 2 Jazzy (or the system's /opt/ros/jazzy) and this workspace's install/
# visible, so nobody sets AMENT_PREFIX_PATH, PYTHONPATH or LD_LIBRARY_PATH by hand.
if [ -n "${BASH_SOURCE[0]:-}" ]; then _slip_here="${BASH_SOURCE[0]}"; else _slip_here="${(%):-%x}"; fi
SLIP_ROOT="$(cd "$(dirname "$_slip_here")/.." && pwd)"
export SLIP_ROOT
unset _slip_here
if [ ! -f "$SLIP_ROOT/install/setup.bash" ]; then
  echo "env.sh: the workspace is not built; run $SLIP_ROOT/scripts/setup.sh" >&2
  return 1 2>/dev/null || exit 1
fi
_slip_nounset=0; case $- in *u*) _slip_nounset=1; set +u;; esac
if [ -f /opt/ros/jazzy/setup.bash ] && [ "${SLIP_USE_WHEELS:-0}" != 1 ]; then
  source /opt/ros/jazzy/setup.bash
  export PATH="$SLIP_ROOT/.venv/bin:$PATH"
  export VIRTUAL_ENV="$SLIP_ROOT/.venv"
else
  export VIRTUAL_ENV="$SLIP_ROOT/.venv"
  export PATH="$VIRTUAL_ENV/bin:$PATH"
  case ":${AMENT_PREFIX_PATH:-}:" in *":$VIRTUAL_ENV:"*) ;; *) export AMENT_PREFIX_PATH="$VIRTUAL_ENV${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}";; esac
  case ":${CMAKE_PREFIX_PATH:-}:" in *":$VIRTUAL_ENV:"*) ;; *) export CMAKE_PREFIX_PATH="$VIRTUAL_ENV${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}";; esac
fi
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# Participants announce themselves every 0.5 s instead of 3 s, so a new one (a `ros2` call, a
# test's node) finds the graph quickly (config/fastdds.xml says why). A profile of your own wins.
# With ROS_STATIC_PEERS (no multicast between hosts), the same with a UDP transport that looks for
# 32 processes per peer host instead of 4 (config/fastdds_static_peers.xml says why).
if [ "$RMW_IMPLEMENTATION" = rmw_fastrtps_cpp ] && [ -z "${FASTRTPS_DEFAULT_PROFILES_FILE:-}" ] \
   && [ -z "${FASTDDS_DEFAULT_PROFILES_FILE:-}" ]; then
  if [ -n "${ROS_STATIC_PEERS:-}" ]; then
    export FASTRTPS_DEFAULT_PROFILES_FILE="$SLIP_ROOT/config/fastdds_static_peers.xml"
  else
    export FASTRTPS_DEFAULT_PROFILES_FILE="$SLIP_ROOT/config/fastdds.xml"
  fi
fi
# One BLAS thread per process: the fleet runs ~20 processes on 2 cores, and threaded OpenBLAS
# made the small X'WX products ~20x slower there (bench/bench_irls.py).
export OPENBLAS_NUM_THREADS="${OPENBLAS_NUM_THREADS:-1}"
# shellcheck disable=SC1091
COLCON_CURRENT_PREFIX="$SLIP_ROOT/install" source "$SLIP_ROOT/install/setup.bash"
[ "$_slip_nounset" = 1 ] && set -u
unset _slip_nounset
