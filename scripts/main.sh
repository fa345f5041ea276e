#!/usr/bin/env bash
# Set up the environment, then run the main job (scripts/main_job.py: bake, previews, Cycles reference, comparison -> out/).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/setup_env.sh"
cd "$root"
exec .venv/bin/python scripts/main_job.py "$@"
