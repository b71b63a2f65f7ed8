"""A cold start compiles the engine's kernel parts side by side, in helper processes.

numba compiles one function at a time, and a cold start (empty numba cache) is
almost all compilation. engine_process's large parts (the strings' chunk pass and
its rare paths, the event handling) are therefore compiled on their own: on a
cold cache two forked helper processes compile them, each saving what it compiled
to numba's cache, while the engine compiles engine_process itself (which calls
its parts by address, ``kernels.part_table``, so it needs none of them). The
engine then loads the parts from the cache for their table.

The helpers are forked, so they start with everything imported (a fresh
interpreter would spend 0.3 s importing numba); they only compile, and leave
with os._exit. The JACK adapter compiles before it opens its client, so no helper
is forked beside a JACK client's threads. The helpers only save time: a part not
in the cache when the engine fills the parts' table (a helper failed or was
abandoned, the cache is read-only) is compiled in-process, so the result never
depends on them. ``UNDERTONE_PREBUILD=0`` turns them off; so does having one
core. How much they save depends on the host running both cores at once
(``benchmark.parallel_cores``).
"""

from __future__ import annotations

import inspect
import os
import select
import signal
import sys
import threading
import time

from numba import typeof

WAIT_S = 60.0        # a helper slower than this is abandoned (its parts compile in-process)
POLL_S = 0.005
_STOP_SIGNALS = {signal.SIGINT, signal.SIGTERM}


def enabled() -> bool:
    """Whether helpers may run here: asked for, forkable, no other Python thread (one
    could hold a lock the child needs), two cores or more."""
    if os.environ.get("UNDERTONE_PREBUILD", "") == "0" or not hasattr(os, "fork"):
        return False
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return threading.active_count() == 1 and (cores or 1) >= 2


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


def plans(entry, entry_types: tuple, schedule, needs: dict, own_types: dict) -> list:
    """Each helper's plan: ``schedule`` holds one tuple of parts per helper, in
    compile order; ``needs`` maps a part to the parts it calls that another
    helper compiles. A plan is a list of ((dispatcher, types), waits), where a
    wait (k, i) is "until helper k has compiled its first i + 1 parts"."""
    where = {part: (k, i) for k, parts in enumerate(schedule) for i, part in enumerate(parts)}
    return [[((part, part_types(entry, entry_types, part, own_types)),
              [where[q] for q in needs.get(part, ())]) for part in parts]
            for parts in schedule]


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
    """Forked helper processes compiling kernels into numba's cache (see ``plans``).

    Helper k writes one byte to pipe k for each part it has compiled (saved to the
    cache, index and data); its sibling reads them. When a helper exits, however
    it exits, its pipe reads end-of-file and nobody waits for its parts any more.
    Two helpers: each pipe has one reader.
    """

    def __init__(self, helper_plans):
        if len(helper_plans) > 2:
            raise ValueError("at most two helpers: each progress pipe has one reader")
        self.pids = []
        pipes = []
        try:
            for _ in helper_plans:
                pipes.append(os.pipe())
            if helper_plans and helper_plans[0]:
                (first, _), _ = helper_plans[0][0]
                _share_registries(first)
            for k, plan in enumerate(helper_plans):
                _fork(k, plan, pipes, self.pids)
        except BaseException:
            self._stop()
            raise
        finally:
            for r, w in pipes:
                os.close(r)
                os.close(w)

    def wait(self, timeout_s: float | None = None) -> list:
        """Wait for every helper (at most WAIT_S); returns their exit statuses (None:
        abandoned)."""
        deadline = time.monotonic() + (WAIT_S if timeout_s is None else timeout_s)
        codes = {}
        try:
            while len(codes) < len(self.pids) and time.monotonic() < deadline:
                for pid in self.pids:
                    if pid not in codes:
                        code = _exit_code(pid)
                        if code is not None:
                            codes[pid] = code
                time.sleep(POLL_S)
        finally:
            self._stop(keep=codes)
        return [codes.get(pid) for pid in self.pids]

    def _stop(self, keep=()) -> None:
        """Kill and reap every helper not in ``keep`` (already reaped)."""
        for pid in self.pids:
            if pid not in keep:
                try:
                    os.kill(pid, signal.SIGKILL)
                    os.waitpid(pid, 0)
                except (ProcessLookupError, ChildProcessError):
                    pass


def _exit_code(pid: int) -> int | None:
    try:
        done, status = os.waitpid(pid, os.WNOHANG)
    except ChildProcessError:         # reaped elsewhere (SIGCHLD ignored)
        return -1
    return os.waitstatus_to_exitcode(status) if done else None


def _share_registries(dispatcher) -> None:
    """numba's first compile in a process fills its typing and target registries
    (0.1 s): done once before forking, the helpers and the engine share it."""
    try:
        dispatcher.typingctx.refresh()
        dispatcher.targetctx.refresh()
    except Exception:
        pass


def _fork(k: int, plan, pipes, pids: list) -> None:
    """Start helper ``k`` (its pid goes to ``pids``); the child runs its plan and never
    returns to the caller."""
    sys.stdout.flush()
    sys.stderr.flush()
    # No Ctrl-C between the fork and the child's own handlers: a KeyboardInterrupt
    # raised there would run the caller's code in the child. The pid is recorded
    # before the mask is restored, where a pending Ctrl-C is delivered.
    blocked = signal.pthread_sigmask(signal.SIG_BLOCK, _STOP_SIGNALS)
    try:
        pid = os.fork()
        if pid == 0:
            try:
                _become_helper(k, plan, pipes, blocked)
            except BaseException as exc:
                print(f"undertone: compile helper {k} failed ({type(exc).__name__}: {exc}); "
                      f"the engine compiles its parts itself", file=sys.stderr, flush=True)
            finally:
                os._exit(1)
        pids.append(pid)
    finally:
        signal.pthread_sigmask(signal.SIG_SETMASK, blocked)


def _become_helper(k: int, plan, pipes, blocked) -> None:
    for sig in _STOP_SIGNALS:       # the caller's handlers are not ours
        signal.signal(sig, signal.SIG_DFL)
    _die_with_parent()
    signal.pthread_sigmask(signal.SIG_SETMASK, blocked)
    reads = {}
    for j, (r, w) in enumerate(pipes):
        if j == k:
            os.close(r)
        else:
            os.close(w)
            reads[j] = r
    _run(plan, pipes[k][1], reads)
    os._exit(0)


def _die_with_parent() -> None:
    """Linux: the kernel kills this helper if the engine's process dies first."""
    try:
        import ctypes
        ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGKILL)   # PR_SET_PDEATHSIG
    except Exception:
        pass       # elsewhere an orphan still stops at its deadline


def _run(plan, done_fd: int, reads: dict) -> None:
    """Compile the plan in order, reporting each part; wait for what others compile."""
    counts = {j: 0 for j in reads}
    gone = set()
    deadline = time.monotonic() + WAIT_S
    for (dispatcher, types), waits in plan:
        while (not all(counts[j] > i or j in gone for j, i in waits)
               and time.monotonic() < deadline):
            _read_progress(reads, counts, gone)
        dispatcher.compile(types)
        try:
            os.write(done_fd, b".")
        except BrokenPipeError:       # the other helper is done: nobody waits for this
            pass


def _read_progress(reads: dict, counts: dict, gone: set) -> None:
    """Count the parts other helpers report (blocks up to POLL_S)."""
    live = {fd: j for j, fd in reads.items() if j not in gone}
    if not live:
        time.sleep(POLL_S)
        return
    poller = select.poll()          # not select(): fd numbers may exceed 1023
    for fd in live:
        poller.register(fd, select.POLLIN)
    for fd, _ in poller.poll(POLL_S * 1000):
        data = os.read(fd, 64)
        if data:
            counts[live[fd]] += len(data)
        else:
            gone.add(live[fd])
