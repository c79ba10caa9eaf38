#!/usr/bin/env bash
# One command per job on a fresh machine; each sets up what it needs first.
#   ./run.sh render [mi-sdf render options]   render scenes/default.xml -> out/default.exr + .png
#   ./run.sh test   [pytest options]          run the test suite
# Set-up: a virtual environment in .venv with the package and its pinned
# dependencies (PyPI), and libLLVM 19 for Dr.Jit (apt-get, when run as root).
set -euo pipefail
cd "$(dirname "$0")"

die() { echo "run.sh: $*" >&2; exit 1; }

pick_python() {
    for py in python3.13 python3.12 python3.11 python3.10 python3; do
        if command -v "$py" >/dev/null 2>&1 &&
           "$py" -c 'import sys; sys.exit(not (3, 10) <= sys.version_info[:2] <= (3, 13))'; then
            echo "$py"; return
        fi
    done
    die "needs CPython 3.10-3.13 (Mitsuba 3.9.1 has wheels for those only)"
}

ensure_llvm() {
    # LLVM 15/16 abort Dr.Jit's first kernel; 17+ works (19 measured).
    [ -n "${DRJIT_LIBLLVM_PATH:-}" ] && return
    if ldconfig -p 2>/dev/null | grep -Eq 'libLLVM(-|\.so\.)(1[7-9]|[2-9][0-9])'; then return; fi
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        echo "run.sh: installing libllvm19 for Dr.Jit's LLVM backend (apt-get)" >&2
        apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19 >/dev/null \
            || die "apt-get install libllvm19 failed"
    else
        die "Dr.Jit needs libLLVM 17 or newer: run 'apt-get install libllvm19' as root, or set DRJIT_LIBLLVM_PATH"
    fi
}

ensure_venv() {
    local stamp=.venv/.installed
    if [ ! -x .venv/bin/python ]; then
        "$(pick_python)" -m venv .venv || die "could not create .venv (is python3-venv installed?)"
    fi
    if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
        .venv/bin/python -m pip install -q --upgrade pip >/dev/null
        .venv/bin/python -m pip install -q -e '.[test,plots]' || die "pip install failed"
        touch "$stamp"
    fi
}

job="${1:-}"; shift || true
case "$job" in
    render)
        ensure_llvm; ensure_venv
        exec .venv/bin/mi-sdf render scenes/default.xml -o out/default.exr "$@" ;;
    test)
        ensure_llvm; ensure_venv
        exec .venv/bin/python -m pytest -q "$@" ;;
    *)
        die "usage: ./run.sh render|test [options]" ;;
esac
