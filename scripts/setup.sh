#!/usr/bin/env bash
# One set-up for a fresh Debian machine, used by the Makefile, .ci/run and the Dockerfile:
# system packages (only when missing), the .venv and the Python packages.
set -euo pipefail
cd "$(dirname "$0")/.."

# System packages: open3d's libusb.
SYSTEM_PACKAGES=(libusb-1.0-0)
# chromium: headless browser for the viewer's Playwright test (tests/browser/).
SYSTEM_PACKAGES+=(chromium)
# redis-server: the networked cloud repository and the distributed task engine (tests start
# their own server on a free loopback port; nothing is started system-wide).
SYSTEM_PACKAGES+=(redis-server)
missing=()
for pkg in "${SYSTEM_PACKAGES[@]}"; do
    dpkg-query -W -f='${Status}' "$pkg" 2>/dev/null | grep -q "install ok installed" || missing+=("$pkg")
done
if [ ${#missing[@]} -gt 0 ]; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    echo "setup: installing system packages: ${missing[*]}"
    $SUDO apt-get update -qq
    DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq --no-install-recommends "${missing[@]}" >/dev/null
fi

PYTHON="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
    echo "setup: creating .venv"
    "$PYTHON" -m venv .venv
fi
# Reinstall only when pyproject.toml or this script changed since the last successful install.
stamp=.venv/.installed-$(cat pyproject.toml scripts/setup.sh | sha256sum | cut -c1-16)
if [ ! -f "$stamp" ]; then
    echo "setup: installing Python packages"
    .venv/bin/python -m pip install -q --upgrade pip
    # compat: the project folder on sys.path by a .pth line; the default editable finder is
    # imported by every Python process of the venv at start-up (~15 ms of CPU each). The
    # mode is transitional in setuptools: where it is gone, the default install.
    .venv/bin/python -m pip install -q -e ".[web,distributed,dev]" --config-settings editable_mode=compat 2>/dev/null ||
        .venv/bin/python -m pip install -q -e ".[web,distributed,dev]"
    rm -f .venv/.installed-*
    touch "$stamp"
fi
# The planners' compiled kernels, ahead of time (planner/_jit.py): a process then loads them
# without importing numba's compiler (~1 s of CPU each). Rebuilt only when a kernel changed.
.venv/bin/python -m scripts.build_kernels
# Bytecode and the sections' attribute docstrings (planner/schema.py) cached once, so that no
# process compiles or parses them again, even with PYTHONDONTWRITEBYTECODE set.
PYTHONDONTWRITEBYTECODE= .venv/bin/python -m compileall -q planner app 2>/dev/null || true
PYTHONDONTWRITEBYTECODE= .venv/bin/python -c "from planner.sections import all_sections; all_sections()"
