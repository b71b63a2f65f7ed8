#!/usr/bin/env bash
# Runs the test suite on a fresh machine: installs what it needs, starts a JACK
# server (dummy driver) for the real-time tests, runs pytest, stops the server.
# Extra arguments go to pytest (e.g. scripts/test.sh -k alf).
set -euo pipefail
root="$(cd "$(dirname "$0")/.." && pwd)"
cd "$root"

# Debian packages the real-time and plugin tests need (only as root, only when
# missing): PortAudio and JACK; the LV2 headers, the jalv host, lilv's tools and
# library (lv2ls, lv2info, lv2_validate, state) and sordi (sord_validate).
if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
  missing=""
  for pkg in libportaudio2 jackd2 lv2-dev jalv lilv-utils sordi; do
    dpkg -s "$pkg" >/dev/null 2>&1 || missing="$missing $pkg"
  done
  if [ -n "$missing" ]; then
    echo "installing$missing" >&2
    apt-get update -qq
    DEBIAN_FRONTEND=noninteractive apt-get install -y -qq --no-install-recommends $missing >/dev/null
  fi
fi

bash "$root/scripts/setup.sh"

# A JACK server with the dummy driver paces callbacks like real hardware.
jack_pid=""
if command -v jackd >/dev/null 2>&1 && ! jack_lsp >/dev/null 2>&1; then
  jackd -R -d dummy -r 48000 -p 128 >"${TMPDIR:-/tmp}/undertone-jackd.log" 2>&1 &
  jack_pid=$!
  if ! timeout 20 jack_wait -w >/dev/null 2>&1; then
    echo "jackd did not start (see ${TMPDIR:-/tmp}/undertone-jackd.log)" >&2
    kill "$jack_pid" 2>/dev/null || true
    jack_pid=""
  fi
fi
cleanup() { [ -n "$jack_pid" ] && kill "$jack_pid" 2>/dev/null && wait "$jack_pid" 2>/dev/null; true; }
trap cleanup EXIT

# In CI the real-time tests must run: a missing JACK server fails them instead of skipping.
if [ "${CI:-}" = "true" ]; then export UNDERTONE_REQUIRE_JACK=1; fi
if [ "$#" -gt 0 ]; then
  .venv/bin/python -m pytest -q "$@"
  exit $?
fi
# The real-time tests first, in a fresh process on a quiet machine (they measure
# xruns against JACK's C example client); then everything else.
rt_tests="tests/test_realtime_jack.py tests/test_portaudio_rt.py tests/test_midi_ring.py tests/test_play_cli.py tests/test_lv2.py tests/test_plugins.py"
rt_status=0
.venv/bin/python -m pytest -q $rt_tests || rt_status=$?
rest_status=0
.venv/bin/python -m pytest -q $(printf -- '--ignore=%s ' $rt_tests) || rest_status=$?
[ "$rt_status" = 0 ] && [ "$rest_status" = 0 ]
