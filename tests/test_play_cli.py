"""`undertone play`: against a running JACK server, notes in, Ctrl-C out, stats complete;
and, with or without one, every missing device reported at once, before anything compiles."""

import ctypes.util
import importlib.util
import json
import os
import shutil
import signal
import subprocess
import sys
import time

import pytest
from console import UNDERTONE

# every test here meets the live JACK server or its timing: see rt_tools/noise.py
pytestmark = pytest.mark.live

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
TOOLS = os.path.join(ROOT, "tests", "rt_tools")
STATS_KEYS = {"callbacks", "xruns", "midi_events", "block_us_p50", "block_us_p99",
              "block_us_max", "buffer_size", "sample_rate", "seconds", "stopped_cleanly"}


def jack_running() -> bool:
    if not shutil.which("jack_lsp"):
        return False
    return subprocess.run(["jack_lsp"], capture_output=True, timeout=10).returncode == 0


@pytest.fixture(scope="module")
def jack():
    if not jack_running():
        if os.environ.get("UNDERTONE_REQUIRE_JACK") == "1":
            pytest.fail("no JACK server running (scripts/test.sh starts one)")
        pytest.skip("no JACK server running; start one with: jackd -d dummy -r 48000 -p 128")


def ports():
    out = subprocess.run(["jack_lsp"], capture_output=True, text=True, timeout=10).stdout
    return out.split()


def test_ctrl_c_stops_cleanly_with_notes_sounding(jack, tmp_path):
    stats = tmp_path / "stats.json"
    env = {**os.environ, "PYTHONPATH": ROOT}
    play = subprocess.Popen([UNDERTONE, "play", "--client-name", "ut_play",
                             "--duration", "60", "--stats", str(stats)], cwd=ROOT, env=env,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        # "playing ..." is printed once the client is active (ports exist earlier).
        first = play.stdout.readline()
        assert first.startswith("playing"), (first, play.stderr.read() if play.poll() else "")
        assert "ut_play:midi_in" in ports()
        schedule = tmp_path / "notes.json"
        schedule.write_text(json.dumps({"events": [[0, [0x90, 55, 100]], [480, [0x90, 76, 90]],
                                                   [960, [0xB0, 1, 90]]]}))
        sent = subprocess.run([sys.executable, os.path.join(TOOLS, "sender.py"), str(schedule),
                               str(tmp_path / "sent.json"), "--to", "ut_play:midi_in",
                               "--lead-s", "0.2", "--name", "ut_play_sender"],
                              cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
        assert sent.returncode == 0, sent.stderr
        time.sleep(1.0)                      # the notes are sounding now
        t0 = time.monotonic()
        play.send_signal(signal.SIGINT)
        out, err = play.communicate(timeout=10)
        elapsed = time.monotonic() - t0
    finally:
        if play.poll() is None:
            play.kill()
    assert play.returncode == 0, err
    assert "Traceback" not in err
    assert elapsed < 1.0, f"took {elapsed:.2f} s to stop"
    # numba ran the callback (the session's engine-library folder is empty): play says
    # how to start quicker next time
    assert "tip: `undertone build-engine`" in out
    data = json.loads(stats.read_text())
    assert STATS_KEYS <= set(data)
    assert data["midi_events"] >= 3
    assert data["stopped_cleanly"] is True
    assert data["callbacks"] > 0.5 * data["seconds"] * data["sample_rate"] / data["buffer_size"]


def test_no_jack_server_is_a_one_line_error(tmp_path):
    env = {**os.environ, "PYTHONPATH": ROOT, "JACK_DEFAULT_SERVER": "no-such-server-here"}
    proc = subprocess.run([UNDERTONE, "play", "--driver", "jack", "--duration", "1"],
                          cwd=ROOT, env=env, capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2
    lines = proc.stderr.strip().splitlines()
    assert len(lines) == 1 and "JACK" in lines[0] and "Traceback" not in proc.stderr


def test_unknown_portaudio_device_lists_what_exists(jack, tmp_path):
    proc = subprocess.run([UNDERTONE, "play", "--driver", "portaudio",
                           "--audio-device", "no such card", "--duration", "1"],
                          cwd=ROOT, env={**os.environ, "PYTHONPATH": ROOT},
                          capture_output=True, text=True, timeout=60)
    assert proc.returncode == 2, proc.stderr
    lines = [l for l in proc.stderr.strip().splitlines() if not l.startswith("ALSA lib")]
    assert len(lines) == 1 and "no such card" in lines[0] and "available" in lines[0]


# --- fail fast, say it once (issue 12, point 6) ---------------------------------------------
# Every device `undertone play` needs is checked before anything compiles: with a cold
# numba cache (compiling takes 5-15 s) a missing one is still one line, exit 2, at once.
FAST_S = 2.0


def cold_env(tmp_path, **extra) -> dict:
    """The environment with a fresh, empty numba cache (nothing compiled yet)."""
    cache = tmp_path / "numba-cache"
    cache.mkdir()
    return {**os.environ, "NUMBA_CACHE_DIR": str(cache), "JACK_NO_START_SERVER": "1",
            **extra}


def compiled_files(env) -> list:
    """Kernels numba wrote into the cold cache (its index and data files)."""
    return [os.path.join(d, f) for d, _, files in os.walk(env["NUMBA_CACHE_DIR"])
            for f in files if f.endswith((".nbi", ".nbc"))]


def play_fails_fast(env, *args):
    """Run the installed command; return its one stderr line once the common
    promises hold: exit 2, exactly one line, no traceback, nothing compiled, fast."""
    t0 = time.monotonic()
    proc = subprocess.run([UNDERTONE, "play", "--duration", "1", *args], cwd=ROOT, env=env,
                          capture_output=True, text=True, timeout=120)
    elapsed = time.monotonic() - t0
    assert proc.returncode == 2, (proc.returncode, proc.stderr)
    assert "Traceback" not in proc.stderr, proc.stderr
    lines = proc.stderr.splitlines()
    assert len(lines) == 1 and lines[0].strip(), f"want one line, got: {proc.stderr!r}"
    assert lines[0].startswith("undertone play: error: "), lines[0]
    assert proc.stdout == "", proc.stdout
    assert elapsed < FAST_S, f"took {elapsed:.2f} s to fail: {lines[0]}"
    assert compiled_files(env) == [], "it compiled before it failed"
    return lines[0]


def no_rtmidi_env(tmp_path) -> dict:
    """Python finds no python-rtmidi: a package named rtmidi first on the path whose
    import fails the way a missing one does (the installed command still runs)."""
    shim = tmp_path / "no-rtmidi"
    (shim / "rtmidi").mkdir(parents=True)
    (shim / "rtmidi" / "__init__.py").write_text(
        "raise ModuleNotFoundError(\"No module named 'rtmidi'\", name='rtmidi')\n")
    path = os.pathsep.join(p for p in (str(shim), os.environ.get("PYTHONPATH")) if p)
    return cold_env(tmp_path, PYTHONPATH=path)


def test_no_jack_server_cold_cache_fails_at_once_with_one_line(tmp_path):
    env = cold_env(tmp_path, JACK_DEFAULT_SERVER=f"undertone-no-such-server-{os.getpid()}")
    line = play_fails_fast(env, "--driver", "jack")
    assert "no JACK server running" in line and "jackd" in line


@pytest.mark.parametrize("midi", [["--virtual-midi", "ut_keys"],
                                  ["--midi-in", "no such keyboard"]])
def test_missing_rtmidi_cold_cache_fails_at_once_with_the_install_hint(jack, tmp_path, midi):
    line = play_fails_fast(no_rtmidi_env(tmp_path), "--client-name", "ut_play_nortmidi", *midi)
    assert "python-rtmidi" in line and "not installed" in line, line
    assert midi[1] in line, line
    assert line.count("pip install 'undertone-engine[realtime]'") == 1, line


def test_unknown_rtmidi_port_cold_cache_fails_at_once(jack, tmp_path):
    line = play_fails_fast(cold_env(tmp_path), "--client-name", "ut_play_noport",
                           "--midi-in", "no such keyboard")
    assert "no MIDI input 'no such keyboard'" in line and "not a JACK port" in line, line
    assert "not an rtmidi" in line and "inputs:" in line, line


def test_midi_in_naming_a_jack_audio_port_fails_at_once(jack, tmp_path):
    port = next(p for p in ports() if p.startswith("system:playback"))
    line = play_fails_fast(cold_env(tmp_path), "--client-name", "ut_play_audioport",
                           "--midi-in", port)
    assert port in line and "not a MIDI output" in line, line


def test_unknown_portaudio_device_cold_cache_fails_at_once(tmp_path):
    if importlib.util.find_spec("sounddevice") is None or not ctypes.util.find_library(
            "portaudio"):
        pytest.skip("no PortAudio here (sounddevice and libportaudio2)")
    line = play_fails_fast(cold_env(tmp_path), "--driver", "portaudio",
                           "--audio-device", "no such card")
    # With no output at all (no JACK server, no sound card) it says so, naming the device.
    assert "no audio output" in line and "no such card" in line, line
