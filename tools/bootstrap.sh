#!/usr/bin/env bash
# Create (or bring up to date) the project's virtual environment, .venv by default.
#
# Works from a fresh clone on a machine with only Python (3.10 to 3.13, with venv/ensurepip)
# and make. Two modes:
#   * a ROS 2 Jazzy is sourced (ROS_DISTRO=jazzy and `python3 -c 'import rclpy'` works): the
#     venv is made from that same interpreter with --system-site-packages, and the sourced
#     rclpy and messages are used; no ROS wheels are installed;
#   * otherwise: ROS 2 Jazzy's Python side is installed from the package index as wheels
#     (ros-jazzy-rclpy[fastrtps], ros-jazzy-common-interfaces).
# Then this package is installed editable with its test, bench, campaign, record, logs, rotorpy and codegen extras, plus colcon and the
# ament index (for the colcon-build test in test/test_packaging.py).
#
# Environment: VENV (default .venv), PYTHON (an interpreter to try first).
# Idempotent: rerunning it on an existing, working venv only installs what is missing.
set -euo pipefail

cd "$(dirname "${BASH_SOURCE[0]}")/.."

VENV=${VENV:-.venv}
export PIP_DISABLE_PIP_VERSION_CHECK=1
export PIP_NO_INPUT=1

say() { printf '[bootstrap] %s\n' "$*"; }
die() { printf '[bootstrap] error: %s\n' "$*" >&2; exit 1; }

# True when $1 is a usable interpreter of a version ROS 2 Jazzy's wheels exist for.
usable_python() {
    "$1" - <<'PY' >/dev/null 2>&1
import sys
import ensurepip  # noqa: F401  (Debian's python3 without python3-venv lacks it)
import venv  # noqa: F401
sys.exit(0 if (3, 10) <= sys.version_info[:2] <= (3, 13) else 1)
PY
}

ros_sourced=0
if [ "${ROS_DISTRO:-}" = "jazzy" ] && python3 -c 'import rclpy' >/dev/null 2>&1; then
    ros_sourced=1
fi

if [ "$ros_sourced" = 1 ]; then
    # rclpy's C extension is built for the ROS interpreter: the venv must use that one.
    candidates="python3"
else
    candidates="${PYTHON:-} python3.12 python3.11 python3.10 python3.13 python3"
fi

py=""
for c in $candidates; do
    command -v "$c" >/dev/null 2>&1 || continue
    if usable_python "$c"; then
        py=$(command -v "$c")
        break
    fi
done
[ -n "$py" ] || die "no Python 3.10..3.13 with venv/ensurepip found (tried: $candidates);
    on Debian/Ubuntu: apt-get install python3-venv"
py_version=$("$py" -c 'import sys; print("%d.%d.%d" % sys.version_info[:3])')

if [ "$ros_sourced" = 1 ]; then
    say "ROS 2 Jazzy is sourced (rclpy importable): using it, no ROS wheels"
fi

if [ -x "$VENV/bin/python" ] && "$VENV/bin/python" -c 'import sys' >/dev/null 2>&1; then
    say "reusing $VENV ($("$VENV/bin/python" -c 'import sys; print(sys.version.split()[0])'))"
else
    if [ -e "$VENV" ]; then
        say "$VENV exists but its python does not run: recreating it"
        rm -rf -- "$VENV"
    fi
    venv_args=()
    if [ "$ros_sourced" = 1 ]; then
        venv_args+=(--system-site-packages)
    fi
    say "creating $VENV with $py (Python $py_version) ${venv_args[*]:-}"
    "$py" -m venv ${venv_args[@]+"${venv_args[@]}"} "$VENV"
fi

pip=("$VENV/bin/python" -m pip install -q)

if [ "$ros_sourced" = 1 ]; then
    # The ROS install's message extensions are compiled against its numpy (1.26 on Ubuntu
    # 24.04): a numpy 2 pulled into the venv (e.g. by the newest cvxpy) would shadow it and
    # break them. Hold numpy where it is; pip then picks a cvxpy that supports it.
    np_version=$("$VENV/bin/python" -c 'import numpy; print(numpy.__version__)' 2>/dev/null || true)
    if [ -n "$np_version" ]; then
        printf 'numpy==%s\n' "$np_version" > "$VENV/ros-constraints.txt"
        pip+=(-c "$VENV/ros-constraints.txt")
        say "holding numpy at the ROS install's $np_version"
    fi
fi

# colcon runs `setup.py` with this interpreter: it needs setuptools in the venv itself
# (Python >= 3.12 venvs come without it). colcon-core requires setuptools < 80 (80 turned
# `setup.py develop` into a pip wrapper without script_dir); ask for the same range up front.
say "installing setuptools (>=64,<80) and wheel"
"${pip[@]}" 'setuptools>=64,<80' wheel

if [ "$ros_sourced" = 0 ]; then
    say "installing ROS 2 Jazzy Python wheels: ros-jazzy-rclpy[fastrtps] ros-jazzy-common-interfaces"
    "${pip[@]}" 'ros-jazzy-rclpy[fastrtps]' ros-jazzy-common-interfaces
fi

# --use-pep517: an editable wheel, whose console scripts land in $VENV/bin. Without it, pip
# (no pyproject.toml here) runs the legacy `setup.py develop`, which obeys setup.cfg's
# [develop] script_dir and puts them in $VENV/lib/reach_ca instead (and which setuptools >= 80
# refuses outright: "command 'develop' has no such option 'script_dir'").
say "installing reach_ca (editable) with extras test, bench, campaign (dask, tqdm, cma), record, logs, rotorpy and codegen"
"${pip[@]}" --use-pep517 -e '.[test,bench,campaign,record,logs,rotorpy,codegen]'

build_tools=(colcon-core colcon-ros colcon-python-setup-py)
if [ "$ros_sourced" = 0 ]; then
    # With a sourced ROS these come from the ROS install (AMENT_PREFIX_PATH / PYTHONPATH).
    build_tools+=(ros-ament-package ros-jazzy-ament-index-python)
fi
say "installing build-path test tools: ${build_tools[*]}"
"${pip[@]}" "${build_tools[@]}"

say "checking imports"
"$VENV/bin/python" - <<'PY'
import importlib
mods = ['rclpy', 'nav_msgs.msg', 'trajectory_msgs.msg', 'numpy', 'scipy', 'cvxpy', 'clarabel',
        'yaml', 'matplotlib', 'pytest', 'hypothesis', 'colcon_core', 'catkin_pkg',
        'ament_index_python', 'distributed', 'tqdm', 'cma', 'rosbags']
missing = []
for m in mods:
    try:
        importlib.import_module(m)
    except Exception as e:  # report every failure, not just the first
        missing.append('%s (%s: %s)' % (m, type(e).__name__, e))
if missing:
    raise SystemExit('[bootstrap] error: not importable: ' + '; '.join(missing))
PY
say "done: $VENV is ready"
