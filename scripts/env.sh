# Source this file (bash or zsh): `source scripts/env.sh`.
# Activates the project's virtual environment and colcon install, so that `import rclpy`,
# `import coverage_msgs.msg` and the node executables work, and gives this shell a private
# ROS 2 graph: a ROS_DOMAIN_ID of its own and localhost-only discovery, unless already set.
# Run scripts/setup.sh (or `make setup`) first.

if [ -n "${BASH_SOURCE:-}" ]; then
  _cov_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
else
  _cov_root="$(cd "$(dirname "$0")/.." && pwd)"
fi
_cov_venv="${COVERAGE_VENV:-$_cov_root/.venv}"

if [ ! -f "$_cov_venv/bin/activate" ] || [ ! -f "$_cov_root/install/local_setup.sh" ]; then
  echo "scripts/env.sh: no environment yet; run scripts/setup.sh (or make setup) first" >&2
  unset _cov_root _cov_venv
  return 1 2>/dev/null || exit 1
fi

# shellcheck disable=SC1091
. "$_cov_venv/bin/activate"
export AMENT_PREFIX_PATH="$_cov_venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
export CMAKE_PREFIX_PATH="$_cov_venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
# The ROS wheels' bootstrapper re-executes every Python start to set LD_LIBRARY_PATH; set it
# here once instead, so processes start once and keep their PID and standard input.
_cov_libs="$_cov_venv/lib"
for _d in "$_cov_venv"/lib/python3.11/site-packages/ros_*.libs; do
  [ -d "$_d" ] && _cov_libs="$_cov_libs:$_d"
done
export LD_LIBRARY_PATH="$_cov_libs${LD_LIBRARY_PATH:+:$LD_LIBRARY_PATH}"
export _ROS_WHEELS_BOOTSTRAP_COMPLETE=1
export RMW_IMPLEMENTATION="${RMW_IMPLEMENTATION:-rmw_fastrtps_cpp}"
# shellcheck disable=SC1091
COLCON_CURRENT_PREFIX="$_cov_root/install" . "$_cov_root/install/local_setup.sh"

# A private graph: localhost discovery and a domain id of this shell's own (0-101 are valid
# for Fast DDS with the default port mapping; 0 is the common default, so skip it).
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$(( ($$ % 100) + 1 ))}"
export COVERAGE_ROOT="$_cov_root"
unset _cov_root _cov_venv _cov_libs _d
