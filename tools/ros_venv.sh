#!/usr/bin/env bash
# A venv for this project layered on a sourced ROS 2 Jazzy, and the workspace built in it:
#   source /opt/ros/jazzy/setup.bash            # or: source /opt/ros2-jazzy-min/env.sh (the shared kit)
#   tools/ros_venv.sh [VENV]                     # default VENV: .venv-ros in the repository (git-ignored)
#   source VENV/bin/activate && source ros2_ws/install/setup.bash
# The venv sees ROS's Python packages (rclpy, generated messages, launch, numpy 1.26): through
# --system-site-packages for a system ROS, plus a .pth file when ROS's Python is itself a venv (the kit). It
# installs requirements-ros-venv.txt with numpy held at ROS's 1.26.4 (constraints-ros.txt); on Ubuntu with the
# apt packages of the README, `pip install -r requirements-ros.txt` alone is enough. Then
# `colcon build --symlink-install` links ros2_ws/src into ros2_ws/install (edits need no rebuild); the build
# fails here if colcon falls back to a copy. Re-running is fast: pip runs only when the requirements changed.
set -euo pipefail
repo=$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)
venv=${1:-$repo/.venv-ros}
[[ -n ${ROS_DISTRO:-} ]] || { echo "ros_venv.sh: source a ROS 2 Jazzy first (ROS_DISTRO is unset)" >&2; exit 2; }
[[ $ROS_DISTRO == jazzy ]] || { echo "ros_venv.sh: ROS_DISTRO is $ROS_DISTRO, this project needs jazzy" >&2; exit 2; }
ros_python=$(command -v python3)
stamp=$venv/.installed
want=$(cat "$repo/requirements-ros-venv.txt" "$repo/requirements-ros.txt" "$repo/constraints-ros.txt" \
    | sha256sum | cut -c1-16)
if [[ ! -f $stamp || $(cat "$stamp") != "$want" ]]; then
    "$ros_python" -m venv --system-site-packages "$venv"
    touch "$venv/COLCON_IGNORE"
    ros_site=$("$ros_python" -c 'import site; print(site.getsitepackages()[0])')
    venv_site=$("$venv/bin/python" -c 'import site; print(site.getsitepackages()[0])')
    [[ $ros_site == "$venv_site" ]] || echo "$ros_site" > "$venv_site/ros_venv.pth"
    "$venv/bin/python" -m pip install --quiet -c "$repo/constraints-ros.txt" -r "$repo/requirements-ros-venv.txt"
    echo "$want" > "$stamp"
fi
"$venv/bin/python" - <<'PY'
import numpy, rclpy, setuptools, torch  # noqa: F401  (ROS's rclpy and the venv's torch side by side)
major = int(setuptools.__version__.split(".")[0])
assert numpy.__version__ == "1.26.4", f"numpy {numpy.__version__}: ROS's messages need 1.26.4"
assert 77 <= major < 80, f"setuptools {setuptools.__version__}: --symlink-install needs >=77.0.3,<80"
PY
cd "$repo/ros2_ws"
# colcon from the venv, so ament_python runs setup.py with the venv's setuptools and console scripts get its python
log=$(mktemp)
"$venv/bin/python" -m colcon build --symlink-install 2>&1 | tee "$log"
if grep -q "falling back to full install" "$log" "$repo"/ros2_ws/log/latest_build/*/stdout_stderr.log 2>/dev/null; then
    echo "ros_venv.sh: colcon fell back to a copy (no --editable in setuptools): edits would need a rebuild" >&2
    rm -f "$log"; exit 1
fi
rm -f "$log"
echo "ready: source $venv/bin/activate && source $repo/ros2_ws/install/setup.bash"
