#!/usr/bin/env bash
# Set up the environment, then run the main job (python -m core main; see core/cli.py).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup_env.sh"
cd "$root"
exec .venv/bin/python -m core main "$@"
