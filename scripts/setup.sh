#!/usr/bin/env bash
# One-shot set-up on a fresh Debian/Ubuntu machine: a libLLVM that Dr.Jit 1.5 can use,
# a virtual environment in .venv, and diffenv installed into it (editable, with the test extra).
# Safe to re-run: each step is skipped when already done.
set -euo pipefail
cd "$(dirname "$0")/.."

# ---- System packages -------------------------------------------------------------
# Dr.Jit 1.5's LLVM backend aborts on libLLVM 15/16 ("Cannot select: fminimum") and
# refuses 14, which is all Debian 12 ships by default; libLLVM 19 works.
have_good_llvm() {
    ls /usr/lib/*/libLLVM-{17,18,19,20,21,22}.so* /usr/lib/*/libLLVM.so.{17,18,19,20,21,22}* \
       /usr/lib/llvm-{17,18,19,20,21,22}/lib/libLLVM*.so* >/dev/null 2>&1
}
if ! have_good_llvm; then
    if command -v apt-get >/dev/null 2>&1; then
        SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
        echo "[setup] installing libllvm19 (Dr.Jit's LLVM backend needs it)"
        $SUDO apt-get update -qq
        DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq libllvm19 >/dev/null
    else
        echo "[setup] no libLLVM >= 17 found and no apt-get: install LLVM 19 and set DRJIT_LIBLLVM_PATH" >&2
        exit 1
    fi
fi
if ! python3 -c 'import venv, ensurepip' >/dev/null 2>&1 && command -v apt-get >/dev/null 2>&1; then
    SUDO=""; [ "$(id -u)" -ne 0 ] && SUDO="sudo"
    $SUDO apt-get update -qq && DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -qq python3-venv >/dev/null
fi

# ---- Python environment ------------------------------------------------------------
PY=${PYTHON:-python3}
if [ ! -x .venv/bin/python ]; then
    echo "[setup] creating .venv"
    "$PY" -m venv .venv
fi
stamp=.venv/.diffenv-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
    echo "[setup] installing diffenv and its dependencies into .venv"
    .venv/bin/python -m pip install -q --upgrade pip
    .venv/bin/python -m pip install -q -e ".[test]"
    touch "$stamp"
fi
