#!/usr/bin/env bash
# Create .venv/ at the repo root (CPython 3.11) and install requirements.txt into it.
# Idempotent: reinstalls only when requirements.txt changed (sha256 stamp inside .venv).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"

py="${PYTHON:-python3.11}"
need="3.11"
ver="$("$py" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || true)"
if [ -z "$ver" ]; then
    echo "setup_env: error: $py not found; install CPython $need (bpy 5.0.1 ships wheels only for $need)" >&2
    exit 1
fi
if [ "$ver" != "$need" ]; then
    echo "setup_env: error: $py is Python $ver, need $need (bpy 5.0.1 ships wheels only for $need)" >&2
    exit 1
fi

if [ ! -x .venv/bin/python ]; then
    echo "setup_env: creating .venv with $py" >&2
    "$py" -m venv .venv
fi
venv_ver="$(.venv/bin/python -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null || true)"
if [ "$venv_ver" != "$need" ]; then
    echo "setup_env: error: .venv is Python ${venv_ver:-unknown}, need $need; remove .venv and rerun" >&2
    exit 1
fi

stamp=.venv/.requirements.sha256
want="$(sha256sum requirements.txt | cut -d' ' -f1)"
if [ "$(cat "$stamp" 2>/dev/null || true)" != "$want" ]; then
    echo "setup_env: installing requirements.txt into .venv" >&2
    .venv/bin/python -m pip install -q -r requirements.txt >&2
    echo "$want" > "$stamp"
fi
