#!/usr/bin/env bash
# One command per job on a fresh machine; each sets up what it needs first.
#   ./run.sh render [SCENE ...] [options]   mi-sdf render; without a scene it renders
#                                           scenes/default.xml -> out/default.exr + .png
#   ./run.sh test   [pytest options]        run the test suite (the CI command: .ci/run)
#   ./run.sh help                           the usage (exit 0; none or an unknown job: exit 2)
# Set-up: a virtual environment in .venv with the package and its pinned
# dependencies (PyPI), and libLLVM 19 for Dr.Jit (apt-get, when run as root).
# Afterwards the command line is .venv/bin/mi-sdf (or: source .venv/bin/activate).
set -euo pipefail
cd "$(dirname "$0")"

say() { echo "run.sh: $*" >&2; }
die() { say "$*"; exit 1; }
SET_UP=0

pick_python() {
    # Probe quietly: a pyenv shim for a version that is not installed prints
    # "command not found" when run.
    for py in python3.13 python3.12 python3.11 python3.10 python3; do
        if command -v "$py" >/dev/null 2>&1 &&
           "$py" -c 'import sys; sys.exit(not (3, 10) <= sys.version_info[:2] <= (3, 13))' \
               >/dev/null 2>&1; then
            echo "$py"; return
        fi
    done
    die "needs CPython 3.10-3.13 (Mitsuba 3.9.1 has wheels for those only)"
}

ensure_llvm() {
    # LLVM 15/16 abort Dr.Jit's first kernel; 17+ works (19 measured).
    [ -n "${DRJIT_LIBLLVM_PATH:-}" ] && return
    # (grep reads all of ldconfig's list: with -q it would stop at the first
    # match, ldconfig could die of SIGPIPE, and pipefail read that as none.)
    if ldconfig -p 2>/dev/null | grep -E 'libLLVM(-|\.so\.)(1[7-9]|[2-9][0-9])' >/dev/null; then
        return
    fi
    if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
        say "installing libllvm19 for Dr.Jit's LLVM backend (apt-get)"
        { apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq libllvm19; } \
            >/dev/null || die "apt-get install libllvm19 failed"
        SET_UP=1
    else
        die "Dr.Jit needs libLLVM 17 or newer: run 'apt-get install libllvm19' as root, or set DRJIT_LIBLLVM_PATH"
    fi
}

ensure_venv() {
    local stamp=.venv/.installed py
    if [ ! -x .venv/bin/python ]; then
        py="$(pick_python)"
        say "creating .venv ($py, $("$py" -c 'import platform; print(platform.python_version())' 2>/dev/null))"
        "$py" -m venv .venv || die "could not create .venv (is python3-venv installed?)"
        SET_UP=1
    fi
    if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
        # pip's own output goes to a log, shown only when a step fails.
        local log=.venv/pip.log
        : > "$log"
        say "upgrading pip"
        .venv/bin/python -m pip install -q --upgrade pip >>"$log" 2>&1 ||
            { tail -n 20 "$log" >&2; die "pip upgrade failed (log: $log)"; }
        say "installing mi_sdf and its dependencies into .venv (pip: mitsuba, drjit, numpy, OpenEXR, pytest, hypothesis, matplotlib, scikit-image, trimesh, fast-simplification, libigl, dask distributed)"
        .venv/bin/python -m pip install -q -e '.[test,plots,mesh,cluster]' >>"$log" 2>&1 ||
            { tail -n 20 "$log" >&2; die "pip install failed (log: $log)"; }
        touch "$stamp"
        SET_UP=1
    fi
    if [ "$SET_UP" = 1 ]; then
        say "set up; call the command line as .venv/bin/mi-sdf (or 'source .venv/bin/activate', then mi-sdf)"
    fi
}

usage() {
    cat <<'EOF'
usage: ./run.sh render [SCENE ...] [mi-sdf render options]
       ./run.sh test   [pytest options]
       ./run.sh help
  render  set up, then mi-sdf render; without a scene it renders
          scenes/default.xml -> out/default.exr + .png
  test    set up, then run the test suite (the CI command: .ci/run)
Set-up (once): .venv with the package and its dependencies, and libLLVM for
Dr.Jit; afterwards the command line is .venv/bin/mi-sdf.
EOF
}

job="${1:-}"; shift || true
case "$job" in
    help|-h|--help)
        usage; exit 0 ;;
    "")
        usage >&2; exit 2 ;;
    render)
        ensure_llvm; ensure_venv
        if [ $# -eq 0 ] || [ "${1#-}" != "$1" ]; then
            # No scene given: the default scene, into out/ unless -o says otherwise.
            out=(-o out/default.exr)
            for arg in "$@"; do
                case "$arg" in -o|-o*|--output|--output=*) out=() ;; esac
            done
            exec .venv/bin/mi-sdf render scenes/default.xml ${out[@]+"${out[@]}"} "$@"
        fi
        exec .venv/bin/mi-sdf render "$@" ;;
    test)
        ensure_llvm; ensure_venv
        exec .venv/bin/python -m pytest -q "$@" ;;
    *)
        say "unknown job '$job'"; usage >&2; exit 2 ;;
esac
