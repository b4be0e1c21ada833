#!/usr/bin/env bash
# Set up vinejax on a fresh Debian 12 / Ubuntu 24.04 machine (or any machine with python3 >= 3.10)
# and run it. Two verbs; each installs whatever is missing first and is safe to run again:
#
#   ./setup.sh demo [ARGS...]   system libraries, .venv, the package; then `vinejax demo ARGS`
#   ./setup.sh test [ARGS...]   the above, CPU torch and the dev extras; then ruff, mypy and
#                               `python -m pytest ARGS`
#
# Everything goes into ./.venv (a virtual environment: the system python is "externally managed",
# PEP 668). The venv sees the system's site-packages, so packages already installed there at a
# suitable version are reused instead of downloaded again; pip installs into .venv only what is
# missing or too old. VINEJAX_ISOLATED_VENV=1 makes a venv that sees nothing of the system's.
set -euo pipefail
cd "$(dirname "$0")"

VENV=.venv
PY="$VENV/bin/python"
TORCH_VERSION=2.13.0
TORCH_CPU_INDEX=https://download.pytorch.org/whl/cpu

say() { printf '\033[1m==> %s\033[0m\n' "$*"; }

as_root() {
    if [ "$(id -u)" -eq 0 ]; then "$@"
    elif command -v sudo >/dev/null; then sudo "$@"
    else echo "setup.sh: need root to run: $*" >&2; exit 1
    fi
}

system_packages() {
    local missing=()
    # pyrealsense2 loads libusb at import time
    if ! ldconfig -p 2>/dev/null | grep -q 'libusb-1.0.so.0'; then missing+=(libusb-1.0-0); fi
    # Debian/Ubuntu ship venv and ensurepip separately from python3
    if ! python3 -c 'import ensurepip, venv' 2>/dev/null; then missing+=(python3-venv); fi
    if [ ${#missing[@]} -gt 0 ]; then
        if ! command -v apt-get >/dev/null; then
            echo "setup.sh: please install: ${missing[*]}" >&2; exit 1
        fi
        say "apt-get install ${missing[*]}"
        as_root env DEBIAN_FRONTEND=noninteractive apt-get update -qq
        as_root env DEBIAN_FRONTEND=noninteractive apt-get install -y -qq "${missing[@]}" >/dev/null
    fi
}

make_venv() {
    if [ ! -x "$PY" ]; then
        local flags=(--system-site-packages)
        [ "${VINEJAX_ISOLATED_VENV:-0}" = 1 ] && flags=()
        say "python3 -m venv ${flags[*]} $VENV"
        python3 -m venv "${flags[@]}" "$VENV"
    fi
}

install_package() {
    say "pip install -e .$1"
    "$PY" -m pip install -q -e ".$1"
}

install_cpu_torch() {
    if "$PY" -c "import torch, sys; sys.exit(not torch.__version__.startswith('$TORCH_VERSION'))" 2>/dev/null; then
        return
    fi
    # The CPU build: an unpinned torch from PyPI is a CUDA build (gigabytes). Use the CPU index when
    # it is reachable, else whatever pip's own configuration offers.
    local index=()
    if "$PY" -c "import urllib.request; urllib.request.urlopen('$TORCH_CPU_INDEX/', timeout=10)" 2>/dev/null; then
        index=(--index-url "$TORCH_CPU_INDEX" --extra-index-url https://pypi.org/simple)
    fi
    say "pip install torch==$TORCH_VERSION (CPU)"
    "$PY" -m pip install -q "torch==$TORCH_VERSION" "${index[@]}"
}

case "${1:-}" in
    demo)
        shift
        system_packages
        make_venv
        install_package ""
        say "vinejax demo $*"
        exec "$VENV/bin/vinejax" demo "$@"
        ;;
    test)
        shift
        system_packages
        make_venv
        install_cpu_torch
        install_package "[dev]"
        say "ruff check"
        "$PY" -m ruff check
        say "mypy vinejax"
        "$PY" -m mypy vinejax
        say "python -m pytest $*"
        exec "$PY" -m pytest "$@"
        ;;
    *)
        echo "usage: ./setup.sh demo [ARGS...] | ./setup.sh test [PYTEST ARGS...]" >&2
        exit 2
        ;;
esac
