#!/usr/bin/env bash
# Runs the test suite on a fresh machine: installs what it needs, then pytest.
# Extra arguments go to pytest (e.g. scripts/test.sh -k alf).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
bash "$root/scripts/setup.sh"
cd "$root"
exec .venv/bin/python -m pytest -q "$@"
