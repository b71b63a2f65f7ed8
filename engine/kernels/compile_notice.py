"""Who hears that numba has begun compiling a kernel (a cache miss).

A machine's first start compiles the kernels for its CPU, which takes seconds with
nothing else to show; later starts load them from numba's cache. An adapter that
faces a person (the CLI) registers a callback here to say so. The kernels stay
silent: ``install`` (called by ``_flags``, which every kernel module imports first)
only forwards numba's ``numba:compile`` events to the callbacks.

Importing this module does not import numba.
"""

from __future__ import annotations

_CALLBACKS: list = []
_INSTALLED = False
_PACKAGE = __name__.split(".")[0] + "."     # our kernels' modules, not other libraries'


def on_compile(callback) -> None:
    """Call ``callback(name)`` (the kernel's name) whenever numba starts compiling one
    of our kernels in this process, from the thread that compiles it."""
    _CALLBACKS.append(callback)


def install() -> None:
    """Forward numba's compile events to the callbacks (once per process)."""
    global _INSTALLED
    if _INSTALLED:
        return
    from numba.core import event

    class _Forward(event.Listener):
        def on_start(self, ev):
            # numba does not catch a listener's error: it would fail the compile (of
            # any numba function in the process, ours or not), so nothing may escape
            try:
                func = getattr((ev.data or {}).get("dispatcher"), "py_func", None)
                module = getattr(func, "__module__", None)
                if not (isinstance(module, str) and module.startswith(_PACKAGE)):
                    return
                for callback in tuple(_CALLBACKS):
                    callback(func.__qualname__)
            except Exception:
                pass

        def on_end(self, ev):
            pass

    event.register("numba:compile", _Forward())
    _INSTALLED = True
