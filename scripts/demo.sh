#!/usr/bin/env bash
# Installs everything (scripts/setup.sh), then runs the main job end to end through the
# real API, queue and worker on embedded defaults (local store, a Redis it starts itself):
#   bash scripts/demo.sh [your-clip.mp4] [--out DIR]
# With no clip it uses the real footage in ../shared/data/real when present, else a clip
# Doppel renders itself.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
exec .venv/bin/doppel demo "$@"
