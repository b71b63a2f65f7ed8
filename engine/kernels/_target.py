"""What numba compiles the kernels for, and the vector width that follows from it.

The lanes kernel puts one string in each SIMD lane, so its chunk width must be the
target's native vector width: 8 float64 on AVX-512, 4 on AVX/AVX2, 2 on SSE2,
NEON and VSX. A wider chunk than the registers splits every operation in two or
four and needs that many more registers (measured on an AVX2 host: width 8 ran
1.0-1.9x slower than width 4 per block, bimodally, its chunk missing the L1).

The width is a pure function of the (triple, cpu name, features) that numba's
JIT uses, which is also numba's cache key (``codegen.magic_tuple()``), so caches
built for different widths never mix. That is why there is no environment
override: the way to another width is numba's own ``NUMBA_CPU_NAME`` with
``NUMBA_CPU_FEATURES`` (on an AVX-512 host ``NUMBA_CPU_NAME=haswell`` alone
still passes the host's ``+avx512f`` features; add ``NUMBA_CPU_FEATURES=""`` to
take the features from the name).
"""

from __future__ import annotations

import functools
import re


def numba_target() -> tuple[str, str, str]:
    """(triple, cpu name, features) exactly as numba's JIT codegen chooses them."""
    import llvmlite.binding as ll
    from numba.core import config
    from numba.core.codegen import get_host_cpu_features

    name = config.CPU_NAME or ll.get_host_cpu_name()
    feats = config.CPU_FEATURES if config.CPU_FEATURES is not None else get_host_cpu_features()
    return ll.get_process_triple(), name, feats


def _flags(feats: str) -> dict:
    out = {}
    for item in feats.split(","):
        item = item.strip()
        if len(item) > 1 and item[0] in "+-":
            out[item[1:]] = item[0] == "+"
    return out


def _from_flags(triple: str, feats: str):
    """(bits, fma) when the feature string decides them, else None (ask LLVM)."""
    if not triple.startswith(("x86_64", "i386", "i686")):
        # aarch64 (NEON) and ppc64le (VSX): 128-bit registers with fused multiply-add.
        return 128, True
    f = _flags(feats)
    fma = f.get("fma")
    if f.get("avx512f") and f.get("evex512", True):
        bits = 512
    elif f.get("avx512f") is False and "avx" in f:
        bits = 256 if f["avx"] else 128
    else:
        return None
    if fma is None:
        return None
    return bits, fma


_PROBE_IR = """
define void @probe(<8 x double>* %a, <8 x double>* %b) {
  %x = load <8 x double>, <8 x double>* %a
  %y = load <8 x double>, <8 x double>* %b
  %z = call <8 x double> @llvm.fma.v8f64(<8 x double> %x, <8 x double> %y, <8 x double> %x)
  store <8 x double> %z, <8 x double>* %a
  ret void
}
declare <8 x double> @llvm.fma.v8f64(<8 x double>, <8 x double>, <8 x double>)
"""


def _ask_llvm(triple: str, name: str, feats: str) -> tuple[int, bool]:
    """Compile one 8-wide fma for the target and read the registers it used (~10 ms)."""
    import llvmlite.binding as ll

    ll.initialize_native_target()
    ll.initialize_native_asmprinter()
    mod = ll.parse_assembly(_PROBE_IR)
    mod.triple = triple
    tm = ll.Target.from_triple(triple).create_target_machine(cpu=name, features=feats, opt=2)
    asm = tm.emit_assembly(mod)
    if "zmm" in asm:
        bits = 512
    elif "ymm" in asm:
        bits = 256
    else:
        bits = 128
    # Without hardware FMA LLVM calls libm's fma() once per element.
    fma = re.search(r"\bv?fmadd|\bfmla\b|\bxvmaddadp\b", asm) is not None
    return bits, fma


@functools.lru_cache(maxsize=None)
def vector_bits(triple: str, name: str, feats: str) -> tuple[int, bool]:
    """(vector register bits, has hardware FMA) of a numba target."""
    decided = _from_flags(triple, feats)
    return decided if decided is not None else _ask_llvm(triple, name, feats)


def lane_width(itemsize: int = 8) -> int:
    """Values of ``itemsize`` bytes per vector register of numba's target (at least 2)."""
    bits, _ = vector_bits(*numba_target())
    return max(2, bits // (8 * itemsize))


def has_fma() -> bool:
    return vector_bits(*numba_target())[1]
