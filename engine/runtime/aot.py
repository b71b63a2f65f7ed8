"""The engine's kernels compiled ahead of time: finding and binding the library, no numba.

A start that finds a library built for this host (``undertone build-engine``, which
``adapters.engine_lib`` carries out) runs the engine's block through it and never
imports numba: numba's import and its first cache load are most of a warm start.

The library is the native core's kernel object (``adapters.plugin.native_core``:
numba's own code for this CPU, so the same samples as the JIT bit for bit) with four
exported entries, ``ute_process``, ``ute_init``, ``ute_reset`` and ``ute_midi``. Each
takes a table of the engine's arrays (4 int64 per array: address, then up to three
dimensions), in the order ``<key>.json`` lists them. It also exports the real-time
callbacks (``adapters.rt_kernels``, named in ``callback_layout.ENTRY_NAMES``), which
``adapters.callback_entries`` hands to JACK and PortAudio.

Found by a key of everything the code depends on (:func:`library_key`): the kernel
sources, numba's and llvmlite's installs, Python, the CPU and the math flags. Any
change gives another key, so a stale library is never used: the JIT runs instead.
Not used (the JIT runs) for float32 lanes, when ``NUMBA_CPU_NAME`` /
``NUMBA_CPU_FEATURES`` choose another target, or with ``UNDERTONE_AOT=0``. The
kernel object writes 2 channels; the engine writes one signal to every channel, so
other channel counts get the library's first channel, the same samples.

Files: ``$UNDERTONE_AOT_DIR``, else ``$XDG_CACHE_HOME/undertone/engine`` (default
``~/.cache/undertone/engine``), ``engine-<key>.so`` beside ``engine-<key>.json``;
the JSON is written last, so a library without it is never loaded.
"""

from __future__ import annotations

import ctypes
import functools
import hashlib
import importlib.util
import json
import os
import platform
import sys
from pathlib import Path

import numpy as np

ENGINE_DIR = Path(__file__).resolve().parents[1]
CHANNELS = 2                 # the kernel object's output is frames x 2 (UT_CHANNELS)
# What the compiled code depends on, besides the kernels: the entries' generator and
# compiler (native_core), the table's views and intrinsics (_native, _native_jit), the
# real-time callbacks and their layout (rt_kernels, callback_layout, the PortAudio and
# event constants they read) and this library's builder.
DEPENDS = ("adapters/_native.py", "adapters/plugin/native_core.py", "adapters/engine_lib.py",
           "adapters/engine_lib.c", "adapters/_native_jit.py", "adapters/rt_kernels.py",
           "adapters/callback_layout.py", "adapters/_portaudio.py", "runtime/events.py",
           "runtime/prebuild.py")
FORMAT = 1                   # of <key>.json


def enabled() -> bool:
    if os.environ.get("UNDERTONE_AOT", "") == "0":
        return False
    # another numba target than the host's: the JIT builds for it, the library cannot
    return not (os.environ.get("NUMBA_CPU_NAME") or os.environ.get("NUMBA_CPU_FEATURES"))


def library_dir() -> Path:
    explicit = os.environ.get("UNDERTONE_AOT_DIR", "")
    if explicit:
        return Path(explicit)
    base = os.environ.get("XDG_CACHE_HOME", "")
    root = Path(base) if os.path.isabs(base) else Path.home() / ".cache"
    return root / "undertone" / "engine"


def _cpu_identity() -> str:
    """This CPU's model and features (Linux: the first processor of /proc/cpuinfo)."""
    try:
        with open("/proc/cpuinfo", encoding="utf-8", errors="replace") as f:
            first = f.read(65536).split("\n\n", 1)[0]
        keep = ("model name", "flags", "vendor_id", "cpu family", "model", "Features",
                "CPU implementer", "CPU part", "CPU architecture")
        return "\n".join(line for line in first.splitlines()
                         if line.split(":", 1)[0].strip() in keep)
    except OSError:
        return f"{platform.machine()} {platform.processor()}"


def _install_identity(name: str) -> str:
    """Where a package is installed and when (a reinstall changes it), without importing it."""
    spec = importlib.util.find_spec(name)
    if spec is None or not spec.origin:
        return f"{name}: missing"
    st = os.stat(spec.origin)
    return f"{name}: {spec.origin} {st.st_size} {st.st_mtime_ns}"


@functools.lru_cache(maxsize=1)
def library_key() -> str:
    """The key of the library this host, these sources and these installs need."""
    h = hashlib.sha1(f"format {FORMAT}\n".encode())
    files = sorted((ENGINE_DIR / "kernels").glob("*.py")) + [ENGINE_DIR / d for d in DEPENDS]
    for path in files:
        h.update(str(path.relative_to(ENGINE_DIR)).encode())
        h.update(path.read_bytes() if path.exists() else b"missing")
    h.update(f"{sys.version} {sys.platform} {_install_identity('numba')} "
             f"{_install_identity('llvmlite')} {_cpu_identity()} "
             f"{os.environ.get('UNDERTONE_STRICT_MATH', '')} "
             f"{os.environ.get('NUMBA_OPT', '')}".encode())
    return h.hexdigest()[:20]


def paths(key: str | None = None) -> tuple[Path, Path]:
    """(library, its manifest) for ``key`` (default: this host's)."""
    stem = library_dir() / f"engine-{key or library_key()}"
    return stem.with_suffix(".so"), stem.with_suffix(".json")


def built(key: str | None = None) -> bool:
    """Whether the library for ``key`` (default: this host's) and its manifest exist."""
    return all(path.exists() for path in paths(key))


class Library:
    """A built library and its manifest (the table's layout); binds engines to it."""

    def __init__(self, so_path: Path, manifest: dict):
        self.path = so_path
        self.manifest = manifest
        self.width = int(manifest["lanes"])
        self._dll = None

    def _load(self):
        if self._dll is None:
            dll = ctypes.CDLL(str(self.path))
            i64, vp = ctypes.c_int64, ctypes.c_void_p
            dll.ute_process.argtypes = (vp, i64, vp, vp, i64, i64)
            dll.ute_process.restype = None
            for name in ("ute_init", "ute_reset"):
                getattr(dll, name).argtypes = (vp,)
                getattr(dll, name).restype = None
            self._dll = dll
        return self._dll

    def address_of(self, name: str) -> int:
        """The address of the exported function ``name`` (0 if the library has none)."""
        try:
            return int(ctypes.cast(getattr(self._load(), name), ctypes.c_void_p).value or 0)
        except (AttributeError, OSError):
            return 0

    def bind(self, engine):
        """``NativeKernels`` on ``engine``'s arrays, or None if they do not match the
        manifest (then the JIT runs)."""
        try:
            return NativeKernels(self._load(), self, engine)
        except (OSError, ValueError, KeyError):
            return None


@functools.lru_cache(maxsize=4)
def _library(so_path: str, manifest_path: str):
    try:
        manifest = json.loads(Path(manifest_path).read_text())
    except (OSError, ValueError):
        return None
    if manifest.get("format") != FORMAT or not Path(so_path).exists():
        return None
    return Library(Path(so_path), manifest)


def find(dtype):
    """The library for an engine of ``dtype`` lanes, or None."""
    if np.dtype(dtype) != np.float64 or not enabled():
        return None
    if not built():
        return None
    return _library(*map(str, paths()))


class NativeKernels:
    """The library's entries on one engine's arrays (see ``runtime.backend``)."""

    def __init__(self, dll, library: Library, engine):
        self.name = "aot"
        self.width = library.width
        self._dll = dll
        self._engine = engine
        m = library.manifest
        if len(m["engine_args"]) != len(engine._process_args):
            raise ValueError("engine_process's arguments differ from the library's")
        args = dict(zip(m["engine_args"], engine._process_args))
        fconst = np.array([float(args[n]) for n in m["fconst"]] or [0.0])
        iconst = np.array([int(args[n]) for n in m["iconst"]] or [0], dtype=np.int64)
        extra = {n: np.zeros(shape, dtype=dt) for n, dt, shape in m["extra"]}
        extra.update(fconst=fconst, iconst=iconst)
        self._arrays = []            # the table points into these: keep them alive
        self._table = np.zeros(4 * len(m["table"]), dtype=np.int64)
        for k, (name, dt, ndim) in enumerate(m["table"]):
            arr = args[name] if name in args else extra[name]
            if (not isinstance(arr, np.ndarray) or arr.dtype != np.dtype(dt) or arr.ndim != ndim
                    or not arr.flags.c_contiguous):
                raise ValueError(f"engine array {name} does not match the library's {dt} "
                                 f"{ndim}-d")
            self._table[4 * k] = arr.ctypes.data
            self._table[4 * k + 1:4 * k + 1 + ndim] = arr.shape
            self._arrays.append(arr)
        self._tp = self._table.ctypes.data
        self._out = np.zeros((engine.max_block, CHANNELS), dtype=np.float32)
        self.prebuild_status = []

    def init(self) -> None:
        self._dll.ute_init(self._tp)

    def reset(self) -> None:
        self._dll.ute_reset(self._tp)

    def process(self, frames: int, out: np.ndarray, rows: np.ndarray, n: int) -> None:
        if rows.dtype != np.float64 or not rows.flags.c_contiguous:
            rows = np.ascontiguousarray(rows, dtype=np.float64)
        if out.shape[1] == CHANNELS and out.dtype == np.float32 and out.flags.c_contiguous:
            self._dll.ute_process(self._tp, frames, out.ctypes.data, rows.ctypes.data,
                                  rows.shape[0], n)
            return
        scratch = self._out[:frames]
        self._dll.ute_process(self._tp, frames, scratch.ctypes.data, rows.ctypes.data,
                              rows.shape[0], n)
        out[:frames] = scratch[:, :1]       # every channel carries the one signal
