"""A start that compiles the kernels says so once, on a terminal; a start that loads them
from numba's cache, or whose stderr is a pipe, says nothing."""

from __future__ import annotations

import os
import pty
import subprocess
import sys

from console import UNDERTONE

NOTICE = "undertone: compiling the kernels for this CPU"
RENDER = ("render", "--preset", "violin-g", "--duration", "0.2", "-o")


def _render_on_a_terminal(tmp_path, cache, name, *extra):
    """The installed command's render with stderr on a pseudo-terminal, stdout a pipe;
    returns (exit status, what the terminal showed)."""
    leader, follower = pty.openpty()
    env = dict(os.environ, NUMBA_CACHE_DIR=str(cache))
    proc = subprocess.Popen([UNDERTONE, *RENDER, name, *extra], cwd=tmp_path, env=env,
                            stdout=subprocess.PIPE, stderr=follower, stdin=subprocess.DEVNULL)
    os.close(follower)
    shown = b""
    while True:
        try:
            chunk = os.read(leader, 4096)
        except OSError:             # the follower closed: the command has ended
            break
        if not chunk:
            break
        shown += chunk
    os.close(leader)
    proc.stdout.read()
    return proc.wait(timeout=600), shown.decode(errors="replace")


def test_a_cold_start_announces_its_compile_once_and_a_warm_one_does_not(tmp_path):
    cache = tmp_path / "numba-cache"          # empty: this start compiles
    status, shown = _render_on_a_terminal(tmp_path, cache, "cold.wav")
    assert status == 0, shown
    assert shown.count(NOTICE) == 1, shown
    status, shown = _render_on_a_terminal(tmp_path, cache, "warm.wav")
    assert status == 0, shown
    assert NOTICE not in shown, shown


def test_quiet_asks_for_silence_on_a_terminal_too(tmp_path):
    status, shown = _render_on_a_terminal(tmp_path, tmp_path / "numba-cache", "q.wav",
                                          "--quiet")
    assert status == 0, shown
    assert NOTICE not in shown, shown


def test_a_compile_is_not_announced_into_a_pipe(tmp_path):
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    proc = subprocess.run([UNDERTONE, *RENDER, "piped.wav"], cwd=tmp_path, env=env,
                          capture_output=True, text=True, timeout=600)
    assert proc.returncode == 0, proc.stderr
    assert NOTICE not in proc.stderr and NOTICE not in proc.stdout


def test_only_our_kernels_compiles_reach_the_callbacks(tmp_path):
    """numba's events from another package's function are not ours to announce; our
    kernel's cache miss is, and its cache hit in the next process is not."""
    probe = (
        "import numba, numpy as np\n"
        "from undertone.engine.kernels import compile_notice, string_modal\n"
        "heard = []\n"
        "compile_notice.on_compile(heard.append)\n"
        "numba.njit(lambda x: x + 1)(1)\n"
        "string_modal.soft_limit(np.float32(0.5))\n"
        "print(heard)\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    runs = [subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                           text=True, timeout=300) for _ in range(2)]
    assert all(r.returncode == 0 for r in runs), [r.stderr[-1000:] for r in runs]
    assert [r.stdout.strip() for r in runs] == ["['soft_limit']", "[]"]


def test_a_listener_never_fails_a_compile(tmp_path):
    """numba does not catch its listeners' errors. Functions without a module (made by
    exec, as numba's own jitclass constructors are), and a callback that raises, must
    still compile: ours and everyone else's."""
    probe = (
        "import numba, numpy as np\n"
        "from numba.experimental import jitclass\n"
        "from undertone.engine.kernels import compile_notice, string_modal\n"
        "def boom(name):\n"
        "    raise RuntimeError('a callback that fails')\n"
        "compile_notice.on_compile(boom)\n"
        "ns = {}\n"
        "exec('def g(x):\\n    return x * 2\\n', ns)\n"
        "@jitclass([('n', numba.int64)])\n"
        "class C:\n"
        "    def __init__(self, n):\n"
        "        self.n = n\n"
        "print(numba.njit(ns['g'])(21), C(3).n, string_modal.soft_limit(np.float32(0.25)))\n")
    env = dict(os.environ, NUMBA_CACHE_DIR=str(tmp_path / "numba-cache"))
    run = subprocess.run([sys.executable, "-c", probe], env=env, capture_output=True,
                         text=True, timeout=300)
    assert run.returncode == 0, run.stderr[-2000:]
    assert run.stdout.split() == ["42", "3", "0.25"]
