#!/usr/bin/env bash
# Installs what the tests need (scripts/setup.sh), then runs the linter and the suite.
# The suite starts its own real servers: Redis, SeaweedFS (S3), the API and RQ workers.
set -euo pipefail
cd "$(dirname "$0")/.."
bash scripts/setup.sh
.venv/bin/ruff check .
exec .venv/bin/python -m pytest -q "$@"
