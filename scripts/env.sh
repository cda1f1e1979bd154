# shellcheck shell=bash
# Source this in bash (`source scripts/env.sh`) for a shell in which the fivebar_ros node
# executables (install/fivebar_ros/lib/fivebar_ros/*), the CLI tools (fivebar-sim, ...),
# `python -c "import fivebar_ros.msg"` and pytest work. `make setup` must have run.
#
# - /opt/ros/jazzy is sourced when present (unless FIVEBAR_USE_PYPI_ROS=1), then .venv is
#   activated, then the colcon install tree (install/setup.bash) is sourced.
# - With the PyPI-wheel ROS, the venv is also put on AMENT_PREFIX_PATH / CMAKE_PREFIX_PATH so that
#   ament_index finds std_msgs & co.
# - DDS stays on this machine: ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST, and ROS_DOMAIN_ID is set
#   to a per-shell value (1..100) unless already set.

_fivebar_root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"

# The setup scripts sourced below (ROS, venv, colcon) do not survive `set -u`: lift it meanwhile.
case $- in *u*) _fivebar_nounset=1; set +u ;; *) _fivebar_nounset=0 ;; esac

# Remove empty and duplicate entries from a colon-separated variable (an empty entry in
# LD_LIBRARY_PATH or PYTHONPATH means "the current directory").
_fivebar_clean_path() {
  local name="$1" value out="" part
  value="${!name-}"
  local IFS=:
  for part in $value; do
    [ -n "$part" ] || continue
    case ":$out:" in *":$part:"*) continue ;; esac
    out="${out:+$out:}$part"
  done
  if [ -n "$out" ]; then export "$name=$out"; else unset "$name"; fi
}

if [ -f /opt/ros/jazzy/setup.bash ] && [ "${FIVEBAR_USE_PYPI_ROS:-0}" != 1 ]; then
  # shellcheck disable=SC1091
  source /opt/ros/jazzy/setup.bash
  _fivebar_ros_mode=system
else
  _fivebar_ros_mode=pypi
fi

if [ -f "$_fivebar_root/.venv/bin/activate" ]; then
  # shellcheck disable=SC1091
  VIRTUAL_ENV_DISABLE_PROMPT=1 source "$_fivebar_root/.venv/bin/activate"
  if [ "$_fivebar_ros_mode" = pypi ]; then
    export AMENT_PREFIX_PATH="$_fivebar_root/.venv${AMENT_PREFIX_PATH:+:$AMENT_PREFIX_PATH}"
    export CMAKE_PREFIX_PATH="$_fivebar_root/.venv${CMAKE_PREFIX_PATH:+:$CMAKE_PREFIX_PATH}"
  fi
else
  echo "scripts/env.sh: $_fivebar_root/.venv does not exist; run 'make setup'" >&2
fi

if [ -f "$_fivebar_root/install/setup.bash" ]; then
  # colcon's setup files work with the venv: they run the venv's python (recorded at build time)
  # and prepend install/fivebar_ros/{bin,lib,lib/python3.X/site-packages} and the ament prefix.
  # shellcheck disable=SC1091
  source "$_fivebar_root/install/setup.bash"
else
  echo "scripts/env.sh: $_fivebar_root/install does not exist; run 'make setup'" >&2
fi

for _fivebar_var in PATH LD_LIBRARY_PATH PYTHONPATH AMENT_PREFIX_PATH CMAKE_PREFIX_PATH; do
  _fivebar_clean_path "$_fivebar_var"
done

export FIVEBAR_ROOT="$_fivebar_root"
export ROS_AUTOMATIC_DISCOVERY_RANGE="${ROS_AUTOMATIC_DISCOVERY_RANGE:-LOCALHOST}"
export ROS_DOMAIN_ID="${ROS_DOMAIN_ID:-$((1 + $$ % 100))}"

[ "$_fivebar_nounset" = 1 ] && set -u
unset _fivebar_root _fivebar_ros_mode _fivebar_var _fivebar_nounset
unset -f _fivebar_clean_path
