"""Build the native core: the engine's kernels and baked instruments behind undertone_core.h.

``build_core(presets, out_dir)`` makes, in ``out_dir``:

* ``undertone_core.o`` -- one relocatable, position-independent object: the
  engine's numba kernels compiled ahead of time (``core_kernels.o``), the baked
  instruments (``core_gen.c``) and the C ABI (``core.c``), linked with ``ld -r``.
  Only the ``ut_*`` functions of undertone_core.h have default visibility; every
  other symbol is hidden, so a plugin linking it exports nothing else.
* ``undertone_core_embed.o`` -- the same with the ``ut_*`` functions hidden too: for
  a plugin (VST3, LV2) that links the core into its own shared object and exports
  only its host entry points;
* ``libundertone_core.a`` (the objects of undertone_core.o) and
  ``libundertone_core.so`` (``cc -shared``: NEEDED libm and libc, no libpython, no
  Py*/numba_* symbol);
* ``undertone_core.h`` (a copy of the ABI) and ``build.json`` (what was built, sizes,
  times).

How it is built
---------------
1. *Bake* (this process). For every preset and rate, a real ``Engine(instrument)``
   is activated (max_block = UT_MAX_BLOCK, 2 channels) and every array of its
   ``_process_args`` is taken as it is after activation -- everything
   ``Engine.activate`` computes in Python (mode tables, body designs, smoothing
   coefficients, lanes) and what its init kernels then write. With it go the MIDI
   translator's arrays (``midi.rt_tables.build_translator`` for the preset's
   mapping) and the preset's parameter values. Arrays are named by
   ``engine_process``'s signature (nothing here lists them), each one's shape is
   recorded (a dimension that follows max_block or max_events is found by
   activating twice and is sized at ``ut_activate``), an array holding one value
   everywhere is stored as that value and the rest as run-length coded 8-byte
   words, identical streams once.
2. *Compile* (a subprocess with an empty numba cache, so that numba's code
   libraries hold their LLVM IR). A generated module (``core_kernels.py``) has
   four ``@njit`` entries taking a table of array addresses and shapes, as
   the real-time callbacks (``rt_kernels``) do: ``core_process`` (``engine_block.engine_process``),
   ``core_midi`` (``midi_kernel.translate_bytes``), ``core_reset`` (what
   ``Engine.reset`` does, and the translator's reset) and ``core_init`` (what
   ``Engine._init_voices`` does: the voices' controls from the global parameters,
   ``update_modes``, ``load_coefficients``, ``update_groups``). Each gets a C-ABI
   function in front (``_native_jit.define_c_entry``, as ``CEntryPoint`` builds
   it, but calling the kernel by symbol). A module may declare more entries to
   export under their own names (``EXPORTED``: the engine library's callbacks,
   ``engine_lib``). One numba library links them all and everything they call,
   the block's parts that the kernels call by address too (``kernels.part_table``:
   the object defines their table, holding the parts' addresses), its
   final module is taken, every function but the entries made internal, dead code removed (numba's CPython wrappers, and
   with them every Python C API reference) and emitted as a PIC object for the
   chosen CPU.
3. *Link* ``core.c`` (the ABI: instances, event queue, chunks, stereo split, output
   sanitising, parameters) and ``core_gen.c`` (the baked data) with it.

Activation then runs without Python: ``ut_activate`` allocates one 64-byte aligned
block, decodes the snapshot of its rate into it and runs ``core_init`` (from the
instance's parameter values, which a host may have set before activating) and
``core_reset``. On the snapshot's own values ``core_init`` rewrites what is already
there, bit for bit, so an instance activated as created starts exactly where an
``Engine`` does.

``cpu``: "native" (this host's CPU and features: the same code numba's JIT makes
here, so the same samples as ``Engine.process`` bit for bit) or a CPU name such as
"x86-64-v3" (numba optimises for that CPU and features only; portable to any
AVX2+FMA x86-64).

The kernels' compilation is most of the build (about 30 s here, on one core);
``$UNDERTONE_CORE_CACHE`` (or ``cache_dir=``) keeps the object between builds, keyed
by everything it depends on (:func:`kernel_digest`).

[main-thread] build time only; needs numba, llvmlite and a C compiler (``cc``,
``ld``, ``ar``). Linux / ELF (x86-64 tested).
"""

from __future__ import annotations

import argparse
import inspect
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from .toolchain import find_compiler

HERE = Path(__file__).resolve().parent
HEADER = HERE / "undertone_core.h"
CORE_C = HERE / "core.c"
DEFAULT_RATES = (44100, 48000, 88200, 96000, 176400, 192000)
PORTABLE_CPU = "x86-64-v3"
# The features x86-64-v3 names (psABI level 3), stated so that numba does not add the
# host's own: AVX, AVX2, BMI1/2, F16C, FMA, LZCNT, MOVBE, XSAVE and what v2 has.
X86_64_V3_FEATURES = ("+sse,+sse2,+sse3,+ssse3,+sse4.1,+sse4.2,+popcnt,+cx16,+sahf,+avx,+avx2,"
                      "+bmi,+bmi2,+f16c,+fma,+lzcnt,+movbe,+xsave,+cmov,+cx8,+fxsr,+mmx")
ALIGN = 64
DIM_BLOCK = -1            # a dimension that is max_block
DIM_EVENTS = -2           # ... that is the event capacity (UT_MAX_EVENTS)
ENTRIES = ("utk_process", "utk_midi", "utk_reset", "utk_init")


def header_constants(path: Path = HEADER) -> dict:
    """The #define'd integers of undertone_core.h (UT_MAX_BLOCK, UT_MAX_EVENTS, ...)."""
    out = {}
    for m in re.finditer(r"^#define\s+(UT_\w+)\s+(\d+)", path.read_text(), re.M):
        out[m.group(1)] = int(m.group(2))
    return out


_H = header_constants()
UT_MAX_BLOCK = _H["UT_MAX_BLOCK"]
UT_MAX_EVENTS = _H["UT_MAX_EVENTS"]
UT_CHANNELS = _H["UT_CHANNELS"]

_DTYPES = {np.dtype(np.float64): ("np.float64", 8), np.dtype(np.float32): ("np.float32", 4),
           np.dtype(np.int64): ("np.int64", 8), np.dtype(np.int32): ("np.int32", 4),
           np.dtype(np.uint8): ("np.uint8", 1), np.dtype(np.int8): ("np.int8", 1)}


# --- what the engine hands engine_process ---------------------------------------------------
@dataclass
class ArraySpec:
    name: str
    dtype: np.dtype
    ndim: int
    dims: tuple          # per dimension: DIM_BLOCK, DIM_EVENTS or 0 (fixed, per snapshot)


def _engine_names():
    from ...kernels import engine_block as EB

    names = list(inspect.signature(EB.engine_process.py_func).parameters)
    if names[:4] != ["frames", "out", "events", "n_events"]:
        raise RuntimeError(f"engine_process's first arguments are {names[:4]}; expected "
                           f"frames, out, events, n_events")
    return names[4:]


def _activated(inst, fs: float, max_block: int, max_events: int):
    from ...runtime.engine import Engine

    e = Engine(inst, "float64")     # the core's kernels are built for float64 lanes
    # numba's kernels write the snapshot (not an engine library a build may have left)
    e.activate(float(fs), max_block, UT_CHANNELS, max_events=max_events, backend="numba")
    return e


def _translator(inst):
    from ...midi import rt_tables
    from ...midi.translator import DEFAULT_MAPPINGS

    return rt_tables.build_translator(inst.midi_map or DEFAULT_MAPPINGS,
                                      pitch_bend_range_semitones=inst.pitch_bend_range_semitones,
                                      mpe=inst.mpe)


def _state(engine, inst) -> tuple[dict, dict]:
    """(arrays by name, scalars by name) of an active engine: engine_process's arguments
    after n_events, the translator's arrays, and the scalars as 1-element groups."""
    names = _engine_names()
    args = engine._process_args
    if len(args) != len(names):
        raise RuntimeError(f"Engine._process_args has {len(args)} values, engine_process "
                           f"takes {len(names)} after n_events")
    arrays, scalars = {}, {}
    for name, value in zip(names, args):
        if isinstance(value, np.ndarray):
            if not value.flags.c_contiguous or value.dtype not in _DTYPES or value.ndim > 3:
                raise RuntimeError(f"engine array {name}: {value.dtype} {value.ndim}-d; "
                                   f"the core takes C-contiguous arrays of up to 3 dimensions")
            arrays[name] = value
        elif isinstance(value, (float, np.floating)):
            scalars[name] = ("f", float(value))
        elif isinstance(value, (int, np.integer)) and not isinstance(value, bool):
            scalars[name] = ("i", int(value))
        else:
            raise RuntimeError(f"engine_process argument {name}: {type(value).__name__}")
    tstate, tfloat, maps = _translator(inst)
    for name, arr in (("tstate", tstate), ("tfloat", tfloat), ("maps", maps)):
        if name in arrays:
            raise RuntimeError(f"engine array named {name} clashes with the translator's")
        arrays[name] = np.ascontiguousarray(arr)
    f = [v for k, (t, v) in scalars.items() if t == "f"]
    i = [v for k, (t, v) in scalars.items() if t == "i"]
    arrays["fconst"] = np.array(f if f else [0.0], dtype=np.float64)
    arrays["iconst"] = np.array(i if i else [0], dtype=np.int64)
    return arrays, scalars


def probe_layout(inst, fs: float = 48000.0) -> tuple[list[ArraySpec], dict]:
    """Every array the core keeps for ``inst``, in table order, with the dimensions that
    follow max_block or the event capacity marked (two activations that differ in both)."""
    a_eng = _activated(inst, fs, UT_MAX_BLOCK, UT_MAX_EVENTS)
    b_eng = _activated(inst, fs, UT_MAX_BLOCK - 1, UT_MAX_EVENTS - 1)
    a, scalars = _state(a_eng, inst)
    b, _ = _state(b_eng, inst)
    specs = []
    for name, arr in a.items():
        dims = []
        for da, db in zip(arr.shape, b[name].shape):
            if da == db:
                dims.append(0)
            elif (da, db) == (UT_MAX_BLOCK, UT_MAX_BLOCK - 1):
                dims.append(DIM_BLOCK)
            elif (da, db) == (UT_MAX_EVENTS, UT_MAX_EVENTS - 1):
                dims.append(DIM_EVENTS)
            else:
                raise RuntimeError(f"engine array {name}: shape {arr.shape} vs {b[name].shape}")
        if any(dims) and not _uniform(arr)[0]:
            raise RuntimeError(f"engine array {name} is sized by max_block/max_events but "
                               f"not one value after activation: the core cannot size it")
        specs.append(ArraySpec(name, arr.dtype, arr.ndim, tuple(dims)))
    return specs, scalars


def _uniform(arr: np.ndarray) -> tuple[bool, int]:
    """(whether every element has one bit pattern, that pattern as an unsigned integer)."""
    flat = arr.reshape(-1)
    if flat.size == 0:
        return True, 0
    u = flat.view({1: np.uint8, 4: np.uint32, 8: np.uint64}[arr.itemsize])
    return bool(np.all(u == u[0])), int(u[0])


# --- run-length coding of 8-byte words --------------------------------------------------------
def rle_encode(words: np.ndarray) -> np.ndarray:
    """Records of a header word (count << 1 | literal) and a value (repeat) or ``count``
    literal words. Runs of 3 or more equal words repeat; the rest are literals."""
    w = np.ascontiguousarray(words, dtype=np.uint64)
    n = w.size
    if n == 0:
        return np.zeros(0, dtype=np.uint64)
    starts = np.flatnonzero(np.concatenate(([True], w[1:] != w[:-1])))
    lengths = np.diff(np.concatenate((starts, [n])))
    out = []
    lit_start = None
    for s, length in zip(starts.tolist(), lengths.tolist()):
        if length >= 3:
            if lit_start is not None:
                out.append(np.array([(s - lit_start) << 1 | 1], dtype=np.uint64))
                out.append(w[lit_start:s])
                lit_start = None
            out.append(np.array([length << 1, w[s]], dtype=np.uint64))
        elif lit_start is None:
            lit_start = s
    if lit_start is not None:
        out.append(np.array([(n - lit_start) << 1 | 1], dtype=np.uint64))
        out.append(w[lit_start:n])
    return np.concatenate(out)


def rle_decode(code: np.ndarray, n_words: int) -> np.ndarray:
    """The inverse of :func:`rle_encode` (core.c has the same loop)."""
    out = np.zeros(n_words, dtype=np.uint64)
    i = o = 0
    while i < code.size:
        h = int(code[i])
        i += 1
        cnt = h >> 1
        if h & 1:
            out[o:o + cnt] = code[i:i + cnt]
            i += cnt
        else:
            out[o:o + cnt] = code[i]
            i += 1
        o += cnt
    if o != n_words:
        raise ValueError("bad run-length code")
    return out


def _words(arr: np.ndarray) -> np.ndarray:
    b = np.ascontiguousarray(arr).reshape(-1).view(np.uint8)
    pad = (-b.size) % 8
    if pad:
        b = np.concatenate((b, np.zeros(pad, dtype=np.uint8)))
    return b.view(np.uint64)


# --- baking -----------------------------------------------------------------------------------
@dataclass
class Baked:
    presets: list            # names
    rates: list              # Hz
    specs: list              # ArraySpec, table order
    snaps: list              # [preset][rate][array] = (shape3, blob_off, blob_words, fill)
    blob: np.ndarray         # uint64
    gparam: list             # [preset] = list of floats
    scalars: dict            # engine_process's scalar arguments: name -> (kind, value)
    info: list               # [preset] = (description, toml text)
    seconds: float


def bake(presets, rates=DEFAULT_RATES) -> Baked:
    """Activate an Engine for every preset and rate and keep its arrays (see module doc)."""
    from ...model import presets as PR
    from ...model import params as P

    t0 = time.perf_counter()
    specs = None
    snaps, gparams, info = [], [], []
    chunks, offsets, total = [], {}, 0
    for name in presets:
        inst = PR.load_instrument(name)
        layout, scalars = probe_layout(inst)
        if specs is None:
            specs, first_scalars = layout, scalars
        elif [(s.name, s.dtype, s.ndim, s.dims) for s in specs] != \
                [(s.name, s.dtype, s.ndim, s.dims) for s in layout]:
            raise RuntimeError(f"preset {name}: the engine's arrays differ from "
                               f"{presets[0]}'s in type or layout")
        per_rate = []
        for fs in rates:
            arrays, _ = _state(_activated(inst, fs, UT_MAX_BLOCK, UT_MAX_EVENTS), inst)
            row = []
            for spec in specs:
                arr = arrays[spec.name]
                shape = [d if k == 0 else k for d, k in zip(arr.shape, spec.dims)]
                shape += [1] * (3 - len(shape))
                same, fill = _uniform(arr)
                if any(spec.dims) and not same:
                    raise RuntimeError(f"{name} at {fs} Hz: engine array {spec.name} is sized "
                                       f"by max_block/max_events but not one value")
                if same:
                    row.append((shape, 0, 0, fill))
                    continue
                code = rle_encode(_words(arr))
                key = code.tobytes()
                if key not in offsets:
                    offsets[key] = total
                    chunks.append(code)
                    total += code.size
                row.append((shape, offsets[key], int(code.size), 0))
            per_rate.append(row)
        snaps.append(per_rate)
        from ...runtime.engine import Engine
        gparams.append([float(x) for x in Engine(inst, "float64").gparam])
        src = PR.resolve(name)
        info.append((inst.description, Path(src).read_text(encoding="utf-8")))
    if len(gparams[0]) != P.N_PARAMS:
        raise RuntimeError("gparam is not the parameter table's length")
    blob = np.concatenate(chunks) if chunks else np.zeros(1, dtype=np.uint64)
    return Baked(list(presets), [float(r) for r in rates], specs, snaps, blob, gparams,
                 first_scalars, info, time.perf_counter() - t0)


# --- generated C: the baked data --------------------------------------------------------------
def _c_string(text: str) -> str:
    b = text.encode("utf-8")
    parts = []
    cur = []
    for ch in b:
        if ch == 0x5C:
            cur.append("\\\\")
        elif ch == 0x22:
            cur.append('\\"')
        elif ch == 0x0A:
            cur.append("\\n")
            parts.append('"' + "".join(cur) + '"')
            cur = []
        elif 0x20 <= ch < 0x7F and ch != 0x3F:     # '?' escaped: no trigraphs
            cur.append(chr(ch))
        else:
            cur.append(f"\\{ch:03o}")
    if cur or not parts:
        parts.append('"' + "".join(cur) + '"')
    return "\n    ".join(parts)


def _c_double(x: float) -> str:
    if x != x:
        return "NAN"
    if x in (float("inf"), float("-inf")):
        return "INFINITY" if x > 0 else "-INFINITY"
    return repr(float(x))


def _constants() -> dict:
    """The engine numbers core.c needs, from the modules that define them."""
    from ...kernels import engine_block as EB
    from ...kernels import midi_kernel as MK
    from ...model import params as P

    return {
        "EV_FIELDS": EB.EV_FIELDS, "EV_OFFSET": EB.EV_OFFSET, "EV_KIND": EB.EV_KIND,
        "EV_CHANNEL": EB.EV_CHANNEL, "EV_KEY": EB.EV_KEY, "EV_NOTE_ID": EB.EV_NOTE_ID,
        "EV_PARAM": EB.EV_PARAM, "EV_VALUE": EB.EV_VALUE, "KIND_PARAM": EB.PARAM,
        "KIND_NOTE_ON": EB.NOTE_ON, "KIND_NOTE_OFF": EB.NOTE_OFF, "KIND_EXPRESSION": EB.EXPRESSION,
        "V_STATE": EB.V_STATE, "IDLE": EB.IDLE, "E_VOICES": EB.E_VOICES,
        "T_DROPPED": MK.T_DROPPED, "N_PARAMS": P.N_PARAMS,
    }


def generate_c(baked: Baked, cpu: str) -> tuple[str, str]:
    """(core_gen.h, core_gen.c) for ``baked``."""
    from ...model import params as P

    from ...kernels import engine_block as EB

    for name in ("EXPR_PRESSURE", "EXPR_BRIGHTNESS", "EXPR_TUNING"):
        if _H.get(f"UT_{name}") != getattr(EB, name):
            raise RuntimeError(f"undertone_core.h UT_{name} = {_H.get(f'UT_{name}')} but the "
                               f"engine's {name} = {getattr(EB, name)}")
    specs = baked.specs
    index = {s.name: i for i, s in enumerate(specs)}
    for need in ("gparam", "chparam", "vinfo", "tstate", "eng"):
        if need not in index:
            raise RuntimeError(f"the engine has no array {need}; core.c needs it")
    for per_rate in baked.snaps:
        for row in per_rate:
            if row[index["gparam"]][0][0] != P.N_PARAMS or \
                    row[index["chparam"]][0][1] != P.N_PARAMS:
                raise RuntimeError("gparam / chparam are not N_PARAMS wide; core.c needs it")
    k = _constants()
    h = ["/* core_gen.h: generated by native_core.py (do not edit): what was baked. */",
         "#ifndef UNDERTONE_CORE_GEN_H", "#define UNDERTONE_CORE_GEN_H", "#include <stdint.h>",
         '#include "undertone_core.h"', "",
         "#define UTG_HIDDEN __attribute__((visibility(\"hidden\")))",
         f"#define UTG_N_PRESETS {len(baked.presets)}", f"#define UTG_N_RATES {len(baked.rates)}",
         f"#define UTG_N_ARRAYS {len(specs)}", f"#define UTG_TABLE_SIZE {4 * len(specs)}",
         f"#define UTG_DIM_BLOCK ({DIM_BLOCK})", f"#define UTG_DIM_EVENTS ({DIM_EVENTS})",
         f"#define UTG_ALIGN {ALIGN}", f'#define UTG_CPU "{cpu}"']
    for name, value in k.items():
        h.append(f"#define UTG_{name} {value}")
    for name in ("gparam", "chparam", "vinfo", "tstate", "eng"):
        h.append(f"#define UTG_A_{name.upper()} {index[name]}")
    h += ["",
          "typedef struct { const char *name; int32_t elem; int32_t ndim; } utg_array;",
          "typedef struct { int64_t shape[3]; int64_t blob_off; int64_t blob_words; "
          "uint64_t fill; } utg_snap;",
          "UTG_HIDDEN extern const utg_array utg_arrays[UTG_N_ARRAYS];",
          "UTG_HIDDEN extern const utg_snap utg_snaps[UTG_N_PRESETS][UTG_N_RATES][UTG_N_ARRAYS];",
          "UTG_HIDDEN extern const uint64_t utg_blob[];",
          "UTG_HIDDEN extern const int64_t utg_blob_words;",
          "UTG_HIDDEN extern const double utg_rates[UTG_N_RATES];",
          "UTG_HIDDEN extern const char *const utg_preset_name[UTG_N_PRESETS];",
          "UTG_HIDDEN extern const char *const utg_preset_description[UTG_N_PRESETS];",
          "UTG_HIDDEN extern const char *const utg_preset_toml[UTG_N_PRESETS];",
          "UTG_HIDDEN extern const double utg_gparam[UTG_N_PRESETS][UTG_N_PARAMS];",
          "UTG_HIDDEN extern const ut_param_info utg_params[UTG_N_PARAMS];",
          "",
          "/* The compiled kernels (core_kernels.o): tab is the table of array addresses",
          " * and shapes (4 int64 per array, in utg_arrays' order). */",
          "UTG_HIDDEN void utk_process(int64_t *tab, int64_t frames, float *out, double *events,",
          "                            int64_t capacity, int64_t n_events);",
          "UTG_HIDDEN int64_t utk_midi(int64_t *tab, const uint8_t *msg, int64_t length,",
          "                            int64_t offset, double *events, int64_t capacity,",
          "                            int64_t n_events);",
          "UTG_HIDDEN void utk_reset(int64_t *tab);",
          "UTG_HIDDEN void utk_init(int64_t *tab);",
          "#endif", ""]
    c = ["/* core_gen.c: generated by native_core.py (do not edit): the baked instruments. */",
         "#include <math.h>", '#include "core_gen.h"', "",
         "const utg_array utg_arrays[UTG_N_ARRAYS] = {"]
    for s in specs:
        c.append(f'    {{"{s.name}", {s.dtype.itemsize}, {s.ndim}}},')
    c += ["};", "", "const utg_snap utg_snaps[UTG_N_PRESETS][UTG_N_RATES][UTG_N_ARRAYS] = {"]
    for p, per_rate in enumerate(baked.snaps):
        c.append(f"  {{ /* {baked.presets[p]} */")
        for r, row in enumerate(per_rate):
            c.append(f"    {{ /* {baked.rates[r]:g} Hz */")
            for spec, (shape, off, words, fill) in zip(specs, row):
                c.append(f"      {{{{{shape[0]}, {shape[1]}, {shape[2]}}}, {off}, {words}, "
                         f"0x{fill:x}ull}}, /* {spec.name} */")
            c.append("    },")
        c.append("  },")
    c += ["};", "", f"const int64_t utg_blob_words = {baked.blob.size};",
          "const uint64_t utg_blob[] = {"]
    words = [f"0x{int(x):x}ull" for x in baked.blob.tolist()]
    for i in range(0, len(words), 8):
        c.append("    " + ",".join(words[i:i + 8]) + ",")
    c += ["};", "", "const double utg_rates[UTG_N_RATES] = {" +
          ", ".join(_c_double(r) for r in baked.rates) + "};", ""]
    for field, values in (("name", baked.presets),
                          ("description", [d for d, _ in baked.info]),
                          ("toml", [t for _, t in baked.info])):
        c.append(f"const char *const utg_preset_{field}[UTG_N_PRESETS] = {{")
        for v in values:
            c.append("    " + _c_string(v) + ",")
        c.append("};")
    c.append("const double utg_gparam[UTG_N_PRESETS][UTG_N_PARAMS] = {")
    for g in baked.gparam:
        c.append("    {" + ", ".join(_c_double(x) for x in g) + "},")
    c += ["};", "const ut_param_info utg_params[UTG_N_PARAMS] = {"]
    for p in P.PARAMS:
        c.append(f"    {{{p.id}, {_c_string(p.key)}, {_c_string(p.name)}, {_c_string(p.unit)}, "
                 f"{_c_double(p.min)}, {_c_double(p.max)}, {_c_double(p.default)}}},")
    c += ["};", ""]
    return "\n".join(h), "\n".join(c)


# --- generated Python: the kernels' entries ----------------------------------------------------
_KERNEL_HEAD = '''"""core_kernels.py: generated by native_core.py (do not edit).

The native core's numba entries: each rebuilds the engine's arrays from a table of
addresses and shapes (4 int64 per array) and calls the engine's kernels, as the
JACK callback does. Compiled ahead of time by native_core (never called from Python).
"""
import numpy as np
from numba import carray, njit

from undertone.engine.adapters._native_jit import voidptr
from undertone.engine.kernels import engine_block as EB
from undertone.engine.kernels import midi_kernel as MK
from undertone.engine.kernels import string_lanes as SL
from undertone.engine.kernels import string_modal as K
from undertone.engine.kernels._flags import KERNEL

ENTRY = dict(KERNEL, cache=False, no_cpython_wrapper=True, no_cfunc_wrapper=True)
TABLE_SIZE = {table_size}
EV_FIELDS = EB.EV_FIELDS
'''


def _view(spec: ArraySpec, slot: int) -> str:
    dt = _DTYPES[spec.dtype][0]
    shape = ", ".join(f"tab[{slot + 1 + d}]" for d in range(spec.ndim))
    return f"    {spec.name} = carray(voidptr(tab[{slot}]), ({shape},), {dt})"


def generate_kernels(specs: list, scalars: dict) -> str:
    """core_kernels.py for the layout (engine_process's arguments by name)."""
    slot = {s.name: 4 * i for i, s in enumerate(specs)}
    by = {s.name: s for s in specs}
    views = "\n".join(_view(s, slot[s.name]) for s in specs)
    names = _engine_names()
    fi = ii = 0
    call = []
    for name in names:
        if name in by:
            call.append(name)
        elif scalars[name][0] == "f":
            call.append(f"fconst[{fi}]")
            fi += 1
        else:
            call.append(f"iconst[{ii}]")
            ii += 1
    # frames never exceeds a dimension that follows max_block (the engine writes mix and
    # probes up to frames)
    block_dims = [f"tab[{slot[s.name] + 1 + d}]" for s in specs
                  for d, k in enumerate(s.dims) if k == DIM_BLOCK]
    limit = "".join(f"\n    if f > {b}:\n        f = {b}" for b in block_dims)
    args = ",\n        ".join(", ".join(call[i:i + 6]) for i in range(0, len(call), 6))
    src = _KERNEL_HEAD.format(table_size=4 * len(specs))
    src += f'''

@njit(**ENTRY)
def core_process(tp, frames, outp, evp, capacity, n_events):
    """engine_process for ``frames`` samples into ``outp`` (frames x 2 float32) with
    ``events[:n_events]`` (capacity x EV_FIELDS float64)."""
    tab = carray(tp, (TABLE_SIZE,), np.int64)
{views}
    f = frames if frames > 0 else 0{limit}
    n = n_events if n_events > 0 else 0
    if n > capacity:
        n = capacity
    if n > order.shape[0]:
        n = order.shape[0]
    cap = capacity if capacity > 0 else 0
    out = carray(outp, (f, {UT_CHANNELS}), np.float32)
    events = carray(evp, (cap, EV_FIELDS), np.float64)
    EB.engine_process(f, out, events, n,
        {args})


@njit(**ENTRY)
def core_midi(tp, msgp, length, offset, evp, capacity, n_events):
    """translate_bytes: the rows of one MIDI message appended at ``offset``; the new count."""
    tab = carray(tp, (TABLE_SIZE,), np.int64)
{views}
    size = length if length > 0 else 0
    cap = capacity if capacity > 0 else 0
    msg = carray(msgp, (size,), np.uint8)
    events = carray(evp, (cap, EV_FIELDS), np.float64)
    return MK.translate_bytes(msg, size, offset, tstate, tfloat, maps, events, n_events)


@njit(**ENTRY)
def core_reset(tp):
    """Engine.reset, and the translator's reset."""
    tab = carray(tp, (TABLE_SIZE,), np.int64)
{views}
    EB.reset_engine(vinfo, vflt, vparam, chparam, eng, lanes, lane_i, lane_f, body_lanes, ist,
                    fst, ctl)
    MK.reset_translator(tstate, tfloat)
    tstate[MK.T_DROPPED] = 0


@njit(**ENTRY)
def core_init(tp):
    """Engine._init_voices: every voice's controls from the global parameters."""
    tab = carray(tp, (TABLE_SIZE,), np.int64)
{views}
    EB.init_voices(gparam, phys, coef, lanes, lane_i, ist, fst, ctl, tgt)
'''
    return src


# --- compiling the kernels into an object (runs in a subprocess, empty numba cache) -----------
def _cpu_options(cpu: str) -> tuple[str, str]:
    import llvmlite.binding as ll

    ll.initialize_native_target()
    ll.initialize_native_asmprinter()
    if cpu == "native":
        return ll.get_host_cpu_name(), ll.get_host_cpu_features().flatten()
    if cpu == PORTABLE_CPU:
        return cpu, X86_64_V3_FEATURES
    return cpu, ""


def _compile_kernels_here(kernel_py: str, out_obj: str, out_ll: str | None, cpu: str) -> dict:
    """[a fresh process] Compile core_kernels.py's entries and emit them as one PIC object."""
    import importlib.util

    import llvmlite.binding as ll
    from numba import types
    from numba.core import cgutils
    from numba.core.compiler_lock import global_compiler_lock
    from numba.core.registry import cpu_target

    from .._native_jit import define_c_entry

    t0 = time.perf_counter()
    spec = importlib.util.spec_from_file_location("undertone_core_kernels", kernel_py)
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    vp, i64 = types.voidptr, types.int64
    entries = (
        ("utk_process", mod.core_process, (vp, i64, vp, vp, i64, i64)),
        ("utk_midi", mod.core_midi, (vp, vp, i64, i64, vp, i64, i64)),
        ("utk_reset", mod.core_reset, (vp,)),
        ("utk_init", mod.core_init, (vp,)),
    )
    # More entries a kernel module may declare, exported under their own names (the
    # engine library's real-time callbacks): (C name, dispatcher, argument types).
    exported = tuple(getattr(mod, "EXPORTED", ()))
    entries += exported
    exported_names = {name for name, _disp, _args in exported}
    ctx = cpu_target.target_context
    codegen = ctx.codegen()
    module = ctx.create_module("undertone_core_entries")
    libraries = []
    for cname, disp, argtypes in entries:
        disp.compile(argtypes)
        cres = disp.overloads[argtypes]
        fndesc = cres.fndesc
        libraries.append(cres.library)
        # the kernel by its name: the libraries linked below define it
        define_c_entry(ctx, module, fndesc, cname,
                       lambda builder, fnty, f=fndesc.llvm_func_name:
                       cgutils.get_or_insert_function(module, fnty, f),
                       void_return=fndesc.restype == types.none)
    # The block's parts are called by address (kernels.part_table): this object links
    # them and holds their table.
    from ...kernels import engine_block, part_table
    from ...runtime import backend

    parts = part_table.linked_parts(engine_block.engine_process, backend.part_types)
    libraries.extend(cres.library for cres in parts.values())
    part_table.define_table(ctx, module, parts)
    t_numba = time.perf_counter() - t0
    with global_compiler_lock:
        lib = codegen.create_library("undertone_core")
        lib.add_ir_module(module)
        for library in libraries:
            lib.add_linking_library(library)
        lib.finalize()
        text = lib.get_llvm_str()
    final = ll.parse_assembly(text)
    kept = set()
    for f in final.functions:
        if f.is_declaration:
            continue
        if f.name in ENTRIES or f.name in exported_names:
            f.linkage = "external"
            f.visibility = "default" if f.name in exported_names else "hidden"
            kept.add(f.name)
        else:
            f.linkage = "internal"
    for g in final.global_variables:
        if g.is_declaration:
            continue
        if g.name == part_table.SYMBOL:
            # Not internal: LLVM would then see a table nobody writes, call the parts
            # directly and could inline them, so the object's arithmetic could differ
            # from numba's (whose calls stay indirect) in the last bit.
            g.linkage = "external"
            g.visibility = "hidden"
        else:
            g.linkage = "internal"
    wanted = set(ENTRIES) | exported_names
    if kept != wanted:
        raise RuntimeError(f"entries missing from the final module: {wanted - kept}")
    cpu_name, features = _cpu_options(cpu)
    target = ll.Target.from_triple(final.triple or ll.get_process_triple())
    tm = target.create_target_machine(cpu=cpu_name, features=features, opt=3, reloc="pic",
                                      codemodel="default")
    pto = ll.create_pipeline_tuning_options(speed_level=3)
    pb = ll.create_pass_builder(tm, pto)
    mpm = ll.create_new_module_pass_manager()
    mpm.add_global_dead_code_eliminate_pass()
    mpm.add_strip_dead_prototype_pass()
    mpm.run(final, pb)
    final.verify()
    obj = tm.emit_object(final)
    Path(out_obj).write_bytes(obj)
    if out_ll:
        Path(out_ll).write_text(str(final))
    undefined = sorted(f.name for f in final.functions if f.is_declaration
                       and not f.name.startswith("llvm."))
    return {"numba_s": t_numba, "total_s": time.perf_counter() - t0, "cpu": cpu_name,
            "features": features, "object_bytes": len(obj), "declared": undefined,
            "ir_functions": sum(1 for f in final.functions if not f.is_declaration)}


def kernel_digest(kernel_py: Path, cpu: str) -> str:
    """What the kernel object depends on: the generated entries, every engine source the
    kernels compile in, the compilers' versions, the CPU and the math flags."""
    import hashlib

    import llvmlite
    import numba

    engine_dir = HERE.parents[1]
    h = hashlib.sha1()
    h.update(Path(kernel_py).read_bytes())
    for path in sorted(engine_dir.rglob("*.py")):
        if "plugin" in path.relative_to(engine_dir).parts[:2]:
            continue
        h.update(str(path.relative_to(engine_dir)).encode())
        h.update(path.read_bytes())
    h.update(Path(__file__).read_bytes())
    h.update(f"{numba.__version__} {llvmlite.__version__} {sys.version} {cpu} "
             f"{_cpu_options(cpu)} {os.environ.get('UNDERTONE_STRICT_MATH', '')} "
             f"{os.environ.get('NUMBA_OPT', '')}".encode())
    return h.hexdigest()


def compile_kernels(kernel_py: Path, out_obj: Path, cpu: str, *, keep_ir: bool = True,
                    cache_dir=None) -> dict:
    """Compile in a subprocess with an empty numba cache (so numba's libraries hold IR).

    ``cache_dir`` (default: $UNDERTONE_CORE_CACHE, unset: none): keep the object there,
    keyed by :func:`kernel_digest`, and reuse it while nothing it depends on changed."""
    cache_dir = cache_dir or os.environ.get("UNDERTONE_CORE_CACHE") or None
    if cache_dir:
        key = kernel_digest(kernel_py, cpu)
        cached = Path(cache_dir) / f"core_kernels-{key}.o"
        meta = cached.with_suffix(".json")
        if cached.exists() and meta.exists():
            shutil.copy(cached, out_obj)
            info = json.loads(meta.read_text())
            info["cached"] = str(cached)
            return info
        info = _compile_fresh(kernel_py, out_obj, cpu, keep_ir)
        Path(cache_dir).mkdir(parents=True, exist_ok=True)
        tmp = cached.with_suffix(f".{os.getpid()}.tmp")
        shutil.copy(out_obj, tmp)
        meta.write_text(json.dumps(info))
        os.replace(tmp, cached)
        return info
    return _compile_fresh(kernel_py, out_obj, cpu, keep_ir)


def _compile_fresh(kernel_py: Path, out_obj: Path, cpu: str, keep_ir: bool) -> dict:
    env = dict(os.environ)
    with tempfile.TemporaryDirectory(prefix="ut-numba-cache-") as cache:
        env["NUMBA_CACHE_DIR"] = cache
        env["UNDERTONE_PREBUILD"] = "0"
        if cpu != "native":
            env["NUMBA_CPU_NAME"] = cpu
            env["NUMBA_CPU_FEATURES"] = _cpu_options(cpu)[1] or "+sse2"
        else:
            env.pop("NUMBA_CPU_NAME", None)
            env.pop("NUMBA_CPU_FEATURES", None)
        report = out_obj.with_suffix(".json")
        cmd = [sys.executable, "-m", "undertone.engine.adapters.plugin.native_core",
               "--compile-kernels", str(kernel_py), str(out_obj), cpu, str(report)]
        if keep_ir:
            cmd.append(str(out_obj.with_suffix(".ll")))
        proc = subprocess.run(cmd, env=env, capture_output=True, text=True)
        if proc.returncode != 0:
            raise RuntimeError(f"compiling the kernels failed:\n{proc.stdout}\n{proc.stderr}")
        return json.loads(report.read_text())


# --- the build ----------------------------------------------------------------------------------
def _target_lanes(cpu: str) -> int:
    """The lanes kernel's width when numba compiles for ``cpu``."""
    import llvmlite.binding as ll
    from numba.core.codegen import get_host_cpu_features

    from ...kernels import _target

    if cpu == "native":
        name, feats = ll.get_host_cpu_name(), get_host_cpu_features()
    else:
        name, feats = _cpu_options(cpu)
    bits, _ = _target.vector_bits(ll.get_process_triple(), name, feats)
    return max(2, bits // 64)


def _this_process_lanes() -> int:
    from ...kernels import string_lanes as SL

    return SL.LANES


def _build_in_target(presets, out: Path, cpu: str, rates, cc: str, shared: bool,
                     cache_dir) -> Path:
    env = dict(os.environ, UNDERTONE_CORE_IN_TARGET="1", UNDERTONE_PREBUILD="0")
    if cpu == "native":
        env.pop("NUMBA_CPU_NAME", None)
        env.pop("NUMBA_CPU_FEATURES", None)
    else:
        env["NUMBA_CPU_NAME"], env["NUMBA_CPU_FEATURES"] = cpu, _cpu_options(cpu)[1] or "+sse2"
    cmd = [sys.executable, "-m", "undertone.engine.adapters.plugin.native_core", "--presets",
           *presets, "-o", str(out), "--cpu", cpu, "--cc", cc, "--rates", *map(str, rates)]
    if cache_dir is not None:
        cmd += ["--cache-dir", str(cache_dir)]
    if not shared:
        cmd.append("--static-only")
    _run(cmd, env=env)
    return out / "libundertone_core.a"


def _run(cmd, cwd=None, env=None):
    proc = subprocess.run(cmd, cwd=cwd, env=env, capture_output=True, text=True)
    if proc.returncode != 0:
        raise RuntimeError(f"{' '.join(map(str, cmd))} failed:\n{proc.stdout}\n{proc.stderr}")
    return proc.stdout


def build_core(presets, out_dir, *, cpu: str = "native", rates=DEFAULT_RATES,
               cc: str | None = None, shared: bool = True, cache_dir=None) -> Path:
    """Build the native core for ``presets`` into ``out_dir``; returns the static archive
    (``libundertone_core.a``). Beside it: undertone_core.o (the same, one object),
    libundertone_core.so (if ``shared``), undertone_core.h and build.json.

    ``cpu``: "native" or a CPU name (see the module docstring); ``rates``: the sample
    rates to bake (Hz); ``cache_dir``: where compiled kernels are kept between builds
    (see :func:`compile_kernels`)."""
    presets = list(presets)
    if not presets:
        raise ValueError("build_core needs at least one preset")
    cc = cc or find_compiler()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    if _target_lanes(cpu) != _this_process_lanes():
        # The baked arrays are laid out in chunks of the kernels' lane width, which
        # follows the CPU they are compiled for: bake where numba targets that CPU.
        if os.environ.get("UNDERTONE_CORE_IN_TARGET"):
            raise RuntimeError(f"numba's target in this process does not give {cpu}'s lane width")
        return _build_in_target(presets, out, cpu, rates, cc, shared, cache_dir)
    times = {}
    t0 = time.perf_counter()
    baked = bake(presets, rates)
    times["bake_s"] = baked.seconds
    kernel_py = out / "core_kernels.py"
    kernel_py.write_text(generate_kernels(baked.specs, baked.scalars))
    gen_h, gen_c = generate_c(baked, cpu)
    (out / "core_gen.h").write_text(gen_h)
    (out / "core_gen.c").write_text(gen_c)
    shutil.copy(HEADER, out / "undertone_core.h")
    t1 = time.perf_counter()
    kreport = compile_kernels(kernel_py, out / "core_kernels.o", cpu, cache_dir=cache_dir)
    times["kernels_s"] = time.perf_counter() - t1
    t2 = time.perf_counter()
    cflags = ["-O2", "-fPIC", "-fvisibility=hidden", "-std=c11", "-Wall", "-Wextra",
              "-Werror=implicit-function-declaration", f"-I{out}"]
    _run([cc, *cflags, "-c", str(CORE_C), "-o", str(out / "core.o")])
    _run([cc, "-O1", "-fPIC", "-fvisibility=hidden", "-std=c11", f"-I{out}", "-c",
          str(out / "core_gen.c"), "-o", str(out / "core_gen.o")])
    _run([cc, *cflags, "-DUT_EMBED", "-c", str(CORE_C), "-o", str(out / "core_embed.o")])
    objs = [str(out / n) for n in ("core.o", "core_gen.o", "core_kernels.o")]
    _run(["ld", "-r", "-o", str(out / "undertone_core.o"), *objs])
    _run(["ld", "-r", "-o", str(out / "undertone_core_embed.o"), str(out / "core_embed.o"),
          *objs[1:]])
    archive = out / "libundertone_core.a"
    if archive.exists():
        archive.unlink()
    _run(["ar", "rcs", str(archive), *objs])
    if shared:
        _run([cc, "-shared", "-fPIC", "-o", str(out / "libundertone_core.so"),
              str(out / "undertone_core.o"), "-lm", "-Wl,--no-undefined", "-Wl,-z,defs"])
    times["c_s"] = time.perf_counter() - t2
    times["total_s"] = time.perf_counter() - t0
    info = {
        "presets": presets, "rates": baked.rates, "cpu": cpu, "times": times,
        "kernels": kreport, "blob_bytes": int(baked.blob.nbytes),
        "arrays": [s.name for s in baked.specs],
        "sizes": {n: (out / n).stat().st_size for n in
                  ("core_kernels.o", "core.o", "core_gen.o", "undertone_core.o",
                   "undertone_core_embed.o", "libundertone_core.a") + (("libundertone_core.so",) if shared else ())},
    }
    (out / "build.json").write_text(json.dumps(info, indent=2))
    return archive


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m undertone.engine.adapters.plugin.native_core",
                                 description="Build Undertone's native core (undertone_core.h).")
    ap.add_argument("--presets", nargs="+", help="preset names (default: all shipped)")
    ap.add_argument("-o", "--out", default="build/undertone_core", help="output directory")
    ap.add_argument("--cpu", default="native", help=f"native or a CPU name ({PORTABLE_CPU})")
    ap.add_argument("--rates", nargs="+", type=float, default=list(DEFAULT_RATES))
    ap.add_argument("--compile-kernels", nargs="+", help=argparse.SUPPRESS)
    ap.add_argument("--cc", help=argparse.SUPPRESS)
    ap.add_argument("--cache-dir", help=argparse.SUPPRESS)
    ap.add_argument("--static-only", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if args.compile_kernels:
        kernel_py, out_obj, cpu, report, *rest = args.compile_kernels
        info = _compile_kernels_here(kernel_py, out_obj, rest[0] if rest else None, cpu)
        Path(report).write_text(json.dumps(info))
        return 0
    from ...model import presets as PR
    names = args.presets or PR.available()
    path = build_core(names, args.out, cpu=args.cpu, rates=args.rates, cc=args.cc,
                      shared=not args.static_only, cache_dir=args.cache_dir)
    info = json.loads((Path(args.out) / "build.json").read_text())
    sys.stdout.write(f"{path}\n{json.dumps(info['times'])}\n{json.dumps(info['sizes'])}\n")
    return 0


if __name__ == "__main__":
    sys.exit(main())
