"""The installed ``undertone`` command, for the commands no other test runs through
it (demo, bench, devices): what each prints must be true, not only printed."""

from __future__ import annotations

import json
import os
import re
import subprocess
import sys
import types

import soundfile as sf
from console import UNDERTONE

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
PART = re.compile(r"^  (.+?)\s+[\d.]+-\s*[\d.]+ s\s+pitch\s+([\d.]+) Hz \(.*?; ([\d.]+) x f0\), "
                  r"regime (\S+), period ([\d.]+) T0, ([\d.]+) slips/period$", re.M)
BETA = 0.1                          # the demo's bow position (presets/demos/alf-slide.toml)


def _undertone(*args, cwd, timeout=600, env=None):
    return subprocess.run([UNDERTONE, *map(str, args)], cwd=cwd, capture_output=True,
                          text=True, timeout=timeout,
                          env=None if env is None else dict(os.environ, **env))


def test_demo_plays_helmholtz_then_alf2_then_alf3(tmp_path):
    """The README's first command: its printed pitches are the mechanism's (PHYSICS.md 5:
    ALF-k's period is (k - (k-1) beta) T0)."""
    proc = _undertone("demo", "-o", "demo.wav", cwd=tmp_path)
    assert proc.returncode == 0, proc.stderr
    parts = PART.findall(proc.stdout)
    assert [(p[0], p[3]) for p in parts] == [("normal bowing", "Helmholtz"),
                                             ("ALF-2 undertone", "ALF-2"),
                                             ("ALF-3 undertone", "ALF-3")], proc.stdout
    for k, (_, _, ratio, _, period, slips) in zip((1, 2, 3), parts):
        expected = k - (k - 1) * BETA
        assert abs(float(period) / expected - 1) < 0.02, (k, period)
        assert abs(float(ratio) * expected - 1) < 0.02, (k, ratio)
        assert float(slips) == 1.0
    info = sf.info(str(tmp_path / "demo.wav"))
    assert info.samplerate == 48000 and info.frames == 9 * 48000
    assert sorted(os.listdir(tmp_path)) == ["demo.wav"]


def test_bench_quick_reports_figures_in_their_units(tmp_path):
    # the engine library it builds goes to a folder of its own, not the session's (where
    # other tests' engines would then find it)
    proc = _undertone("bench", "--quick", "--json", "b.json", cwd=tmp_path, timeout=900,
                      env={"UNDERTONE_AOT_DIR": str(tmp_path / "engine-lib")})
    assert proc.returncode == 0, proc.stderr
    report = json.loads((tmp_path / "b.json").read_text())
    assert report["quick"] is True
    per_voice = report["per_voice"]
    assert per_voice and all(r["ns_per_sample"] > 0 for r in per_voice), per_voice
    ceilings = report["ceilings"]
    for c in ceilings:      # the ceiling is a voice count measured under its bound (how
        assert c["tried"] and c["tried"][0] == 1, c     # many: speed, not tested here)
        if c["ceiling"]:
            assert c["ceiling"] == c["measured"]["voices"] in c["tried"], c
            assert c["measured"]["p99_fraction"] < 0.5, c
            assert c["measured"]["p99_us"] < c["measured"]["period_us"], c
    assert report["cold_start"]["seconds"] > report["warm_start"]["seconds"] > 0
    # the warm start through numba's cache and through the engine library (built by the
    # bench), and a cold start that finds neither cache nor library
    assert (report["warm_start"]["backend"], report["warm_start_aot"]["backend"],
            report["cold_start"]["backend"]) == ("numba", "aot", "numba"), report
    assert report["warm_start_aot"]["build_s"] > 0
    # `undertone play` against the bench's own JACK server, with and without the library:
    # the callback and the block ran the back ends claimed (no numba with the library)
    assert (report["play_start_aot"]["backend"], report["play_start"]["backend"]) == \
        ("aot/aot", "numba/numba"), report
    assert report["play_start_aot"]["repeats"] == report["play_start"]["repeats"] == 3
    cr = report["c_reference"]                  # the C reference of the same run
    assert cr["ns_per_sample"] > 0 and cr["grid_intervals"] == 116
    assert cr["ratio_128"] == report["ceilings"][0]["ceiling"] / cr["voices_128"]
    # Each build the host can run, at the lane width its target gives (issue 14): the
    # host's own, and AVX2 (haswell) on an x86-64 with 256-bit vectors or wider.
    from undertone.engine.kernels import _target
    from undertone.engine.kernels import string_lanes as SL
    builds = {b["build"]: b for b in report["builds"]}
    assert builds["native"]["lane_width"] == SL.LANES == report["machine"]["lane_width"]
    assert builds["native"]["ceiling_128"] >= 1 and builds["native"]["voice_ns"] > 0
    # ... and with float32 lanes: chunks twice as wide, their own ceiling
    assert builds["native"]["lane_width_f32"] == 2 * SL.LANES
    assert builds["native"]["ceiling_128_f32"] >= 1
    triple, name, feats = _target.numba_target()
    if triple.startswith("x86_64") and _target.vector_bits(triple, name, feats)[0] >= 256:
        hsw = builds["AVX2 (haswell)"]
        assert hsw["target"] == "haswell" and hsw["lane_width"] == 4 and hsw["fma"], hsw
        assert hsw["ceiling_128"] >= 1 and hsw["voice_ns"] > 0, hsw
        assert hsw["ceiling_vs_c_voices"] == hsw["ceiling_128"] / cr["voices_128"]
        assert hsw["lane_width_f32"] == 8 and hsw["ceiling_128_f32"] >= 1, hsw


def test_devices_lists_the_three_kinds(tmp_path):
    proc = _undertone("devices", cwd=tmp_path, timeout=120)
    assert proc.returncode == 0, proc.stderr
    heads = [line for line in proc.stdout.splitlines() if not line.startswith(" ")]
    assert heads == ["JACK:", "PortAudio outputs:", "MIDI inputs (rtmidi):"], proc.stdout


def test_devices_says_what_is_missing_for_midi(monkeypatch):
    """python-rtmidi missing: how to install it; installed but no API works (no JACK
    server, no ALSA sequencer): what to start, not a pip command that changes nothing."""
    from undertone.cli import cmd_devices
    from undertone.engine.adapters import preflight

    monkeypatch.setitem(sys.modules, "rtmidi", None)          # not installed
    missing = cmd_devices._midi()
    assert len(missing) == 1 and preflight.INSTALL_RTMIDI in missing[0], missing
    # installed, and every API it has fails to open (as without JACK or /dev/snd/seq)
    apis = {f"API_{name}": i for i, name in enumerate(preflight.RTMIDI_APIS)}
    monkeypatch.setitem(sys.modules, "rtmidi", types.SimpleNamespace(
        get_compiled_api=lambda: list(apis.values()), **apis))
    none_works = cmd_devices._midi()
    assert len(none_works) == 1 and "start a JACK server" in none_works[0], none_works
    assert preflight.INSTALL_RTMIDI not in none_works[0], none_works
