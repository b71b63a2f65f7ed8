"""Build the engine's ahead-of-time library for this host (``undertone build-engine``).

``build()`` makes ``runtime.aot``'s library: the native core's kernel object for
this CPU (``plugin.native_core``: generated entries on a table of the engine's arrays,
and the real-time callbacks of ``rt_kernels`` exported by name; compiled by numba in
a subprocess with an empty cache and emitted as one object, kept between builds in
the plugin kernel cache), linked with ``engine_lib.c`` (the exported entries) into
``engine-<key>.so``, then its manifest ``engine-<key>.json`` (the table's order and
the lanes' width), written last.

[main-thread] build time only; needs numba, llvmlite and a C compiler. Minutes on a
slow machine (most of it the kernels' compilation, once).
"""

from __future__ import annotations

import json
import os
import subprocess
import tempfile
import time
from pathlib import Path

from ..errors import UndertoneError
from ..runtime import aot

HERE = Path(__file__).resolve().parent
SHIM_C = HERE / "engine_lib.c"
LAYOUT_PRESET = "violin"      # any preset: the engine's arrays have one layout for all


# The real-time callbacks, exported under their own names (callback_entries finds them).
CALLBACKS_PY = '''

from undertone.engine.adapters import rt_kernels as _RT
from undertone.engine.adapters.callback_layout import ENTRY_NAMES as _NAMES

EXPORTED = tuple((_NAMES[k], _RT.ENTRIES[k][0], _RT.ENTRIES[k][1]) for k in _RT.LIBRARY_ENTRIES)
'''


def manifest(specs, scalars, names, extra, lanes: int) -> dict:
    """The table the library's entries read, in order, and how to fill it. ``extra``:
    the table's arrays the engine does not own (the MIDI translator's), by name; the
    library needs their shapes only (the engine never calls its MIDI entry)."""
    return {
        "format": aot.FORMAT,
        "lanes": int(lanes),
        "engine_args": list(names),
        "fconst": [n for n in names if n in scalars and scalars[n][0] == "f"],
        "iconst": [n for n in names if n in scalars and scalars[n][0] == "i"],
        "table": [[s.name, str(s.dtype), int(s.ndim)] for s in specs],
        "extra": [[name, str(arr.dtype), list(arr.shape)] for name, arr in extra.items()],
    }


def build(*, force: bool = False, progress=None) -> Path:
    """Build this host's library unless it exists (``force``: again); its path.

    ``progress(text)``: told what each step is doing. UndertoneError (one line) when
    the library cannot be built here."""
    say = progress or (lambda text: None)
    if not aot.enabled():
        raise UndertoneError("the engine library is built for this host's own CPU: unset "
                             "NUMBA_CPU_NAME / NUMBA_CPU_FEATURES and UNDERTONE_AOT=0")
    from .plugin import native_core, toolchain
    from ..kernels import lanes_simd
    from ..model import presets

    cc = toolchain.find_compiler()
    so, js = aot.paths()
    if aot.built() and not force:
        return so
    t0 = time.perf_counter()
    say("probing the engine's arrays")
    inst = presets.load_instrument(LAYOUT_PRESET)
    specs, scalars = native_core.probe_layout(inst)
    tstate, tfloat, maps = native_core._translator(inst)
    extra = {"tstate": tstate, "tfloat": tfloat, "maps": maps}
    names = native_core._engine_names()
    so.parent.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="undertone-engine-lib-", dir=so.parent) as tmp:
        tmp = Path(tmp)
        kernel_py = tmp / "core_kernels.py"
        kernel_py.write_text(native_core.generate_kernels(specs, scalars) + CALLBACKS_PY)
        say("compiling the kernels for this CPU (the long step: a minute or more, once)")
        report = native_core.compile_kernels(kernel_py, tmp / "core_kernels.o", "native",
                                             keep_ir=False, cache_dir=toolchain.kernel_cache_dir())
        say("linking")
        lib = tmp / so.name
        proc = subprocess.run([cc, "-O2", "-fPIC", "-shared", "-fvisibility=hidden", "-o", str(lib),
                               str(SHIM_C), str(tmp / "core_kernels.o"), "-lm",
                               "-Wl,--no-undefined"], capture_output=True, text=True)
        if proc.returncode != 0:
            raise UndertoneError(f"linking the engine library failed: "
                                 f"{(proc.stderr or proc.stdout).strip().splitlines()[-1:]}")
        info = manifest(specs, scalars, names, extra, lanes_simd.LANES)
        info.update(key=aot.library_key(), build_s=round(time.perf_counter() - t0, 2),
                    kernels_cached=bool(report.get("cached")), built=time.time())
        os.replace(lib, so)
        part = tmp / js.name
        part.write_text(json.dumps(info, indent=1))
        os.replace(part, js)          # last: a library without its manifest is never loaded
    return so


def remove() -> list:
    """Remove every engine library (all keys); the paths removed."""
    gone = []
    for path in sorted(aot.library_dir().glob("engine-*")):
        if path.suffix in (".so", ".json"):
            path.unlink(missing_ok=True)
            gone.append(path)
    return gone
