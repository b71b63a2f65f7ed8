#!/usr/bin/env bash
# Creates .venv and installs Undertone with everything its tests and figures need.
# Sourced by demo.sh and test.sh; safe to run again (it only adds what is missing).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
cd "$root"
PY="${PYTHON:-python3}"
if [ ! -x .venv/bin/python ]; then
  "$PY" -m venv .venv
fi
stamp=.venv/.undertone-installed
if [ ! -f "$stamp" ] || [ pyproject.toml -nt "$stamp" ]; then
  # pip's and setuptools' chatter goes to a log, shown only if the install fails.
  log=.venv/install.log
  echo "setting up .venv: installing Undertone and its packages (about a minute the first time)" >&2
  if ! { .venv/bin/python -m pip install --quiet --upgrade pip &&
         .venv/bin/python -m pip install --quiet -e ".[test,plot]"; } >"$log" 2>&1; then
    cat "$log" >&2
    echo "setup failed: pip could not install Undertone (its output is above and in $root/$log)" >&2
    exit 1
  fi
  touch "$stamp"
fi
# Bytecode for the checkout's modules, even where PYTHONDONTWRITEBYTECODE is set: without
# it every start-up compiles them again (~95 ms of a ~1 s warm start measured here).
.venv/bin/python -m compileall -q engine cli undertone presets >/dev/null || true
