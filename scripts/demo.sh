#!/usr/bin/env bash
# The main job on the built-in default: render the ALF demo to WAV and print
# the measured pitch of each part. Usage: scripts/demo.sh [OUT.wav]
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
bash "$root/scripts/setup.sh"
exec "$root/.venv/bin/undertone" demo -o "${1:-undertone-demo.wav}"
