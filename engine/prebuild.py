"""A cold start compiles the engine's kernel parts side by side, in helper processes.

numba compiles one function at a time, and a cold start (empty numba cache) is
almost all compilation: about 7 s for engine_process on this machine, serially.
engine_process's large parts (the strings' chunk pass and its rare paths, the
event handling) are compiled on their own, so on a cold cache two helper
processes compile them, each saving what it compiled to numba's cache. When the
engine then compiles engine_process, numba loads the parts from the cache and
only engine_process itself is compiled in-process.

The helpers are forked, so they start with everything already imported (a fresh
interpreter would spend 0.3 s importing numba). They only save time: a part that
is not in the cache when engine_process is compiled (a helper failed or was
abandoned, the cache is read-only) is compiled in-process as before, so the
result never depends on them. ``UNDERTONE_PREBUILD=0`` turns them off; so does
having one core, or other Python threads running (forking those is unsafe).
"""

from __future__ import annotations

import inspect
import os
import select
import signal
import threading
import time

from numba import typeof

WAIT_S = 120.0       # a helper slower than this is abandoned (its parts compile in-process)
NEED_WAIT_S = 60.0   # a part needed from the other helper and not there by then is compiled here
POLL_S = 0.005


def enabled() -> bool:
    if os.environ.get("UNDERTONE_PREBUILD", "") == "0" or not hasattr(os, "fork"):
        return False
    if threading.active_count() > 1:
        return False
    return len(os.sched_getaffinity(0)) >= 2


def arg_types(values) -> tuple:
    """numba's types for a call with these argument values."""
    return tuple(typeof(v) for v in values)


def part_types(entry, entry_types: tuple, part, own_types: dict) -> tuple:
    """The types ``part`` is compiled for when ``entry`` (or its parts) call it.

    Each of the part's arguments is the entry's argument of the same name, or is
    typed in ``own_types`` (values the entry and its parts compute).
    """
    by_name = dict(zip(inspect.signature(entry.py_func).parameters, entry_types))
    by_name.update(own_types)
    return tuple(by_name[name] for name in inspect.signature(part.py_func).parameters)


def cache_writable(dispatcher) -> bool:
    """Whether ``dispatcher`` saves what it compiles (helpers are useless otherwise)."""
    try:
        path = dispatcher._cache.cache_path
        os.makedirs(path, exist_ok=True)
        return os.access(path, os.W_OK)
    except Exception:
        return False


def is_cached(dispatcher, types: tuple) -> bool | None:
    """Whether numba's cache holds ``dispatcher`` compiled for ``types``; None if unknown.

    numba has no public query, so this reads its cache index the way its own
    loader does; on a numba whose internals differ the answer is None.
    """
    try:
        cache = dispatcher._cache
        key = cache._index_key(types, dispatcher.targetctx.codegen())
        return key in cache._cache_file._load_index()
    except Exception:
        return None


class Helpers:
    """Forked helper processes compiling kernels into numba's cache."""

    def __init__(self, plans):
        """``plans``: one list per helper of (kernel, needs) in compile order. A
        kernel is (dispatcher, argument types); ``needs`` are (kernel, helper index):
        kernels another helper compiles, waited for in the cache first."""
        self.pids = []
        if plans and plans[0]:
            _share_registries(plans[0][0][0][0])
        # Helper k holds the only write end of pipe k: when it exits, however it
        # exits, the pipe reads end-of-file and nobody waits for its kernels any more.
        pipes = [os.pipe() for _ in plans]
        for k, plan in enumerate(plans):
            pid = os.fork()
            if pid == 0:
                try:            # whatever happens, the child never returns into the caller
                    for j, (_, w) in enumerate(pipes):
                        if j != k:
                            os.close(w)
                    _run(plan, [r for r, _ in pipes])
                finally:
                    os._exit(1)
            self.pids.append(pid)
        for r, w in pipes:
            os.close(r)
            os.close(w)

    def wait(self, timeout_s: float = WAIT_S) -> list:
        """Wait for every helper; returns their exit statuses (None: abandoned)."""
        deadline = time.monotonic() + timeout_s
        codes = {}
        while len(codes) < len(self.pids) and time.monotonic() < deadline:
            for pid in self.pids:
                if pid not in codes:
                    done, status = os.waitpid(pid, os.WNOHANG)
                    if done:
                        codes[pid] = os.waitstatus_to_exitcode(status)
            time.sleep(POLL_S)
        for pid in self.pids:
            if pid not in codes:
                os.kill(pid, signal.SIGKILL)
                os.waitpid(pid, 0)
        return [codes.get(pid) for pid in self.pids]


def _share_registries(dispatcher) -> None:
    """numba's first compile in a process fills its typing and target registries
    (0.1 s): done once before forking, the helpers and the engine share it."""
    try:
        dispatcher.typingctx.refresh()
        dispatcher.targetctx.refresh()
    except Exception:
        pass


def _gone(read_end) -> bool:
    """Whether the helper holding this pipe's write end has exited (end-of-file)."""
    return bool(select.select([read_end], [], [], 0)[0]) and os.read(read_end, 1) == b""


def _run(plan, lives) -> None:
    """A helper's life: compile its plan, then leave without the parent's exit handlers."""
    for (dispatcher, types), needs in plan:
        deadline = time.monotonic() + NEED_WAIT_S
        while (time.monotonic() < deadline
               and not all(is_cached(d, t) or _gone(lives[k]) for (d, t), k in needs)):
            time.sleep(POLL_S)
        dispatcher.compile(types)
    os._exit(0)
