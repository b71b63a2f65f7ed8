"""The lanes kernel's width follows numba's target, and the physics does not.

The chunk width is the target's vector width (``kernels._target``): 8 float64 on
AVX-512, 4 on AVX2, 2 on SSE2. The same notes played through the engine built for
other targets (subprocesses with ``NUMBA_CPU_NAME`` and ``NUMBA_CPU_FEATURES=""``)
must give the same regimes, the same pitches and the same bow velocities. SSE2
has no FMA, so its multiply-adds round twice: a bowed string amplifies that
(PHYSICS.md 6), so the velocities are compared to 1e-9 over the first
EXACT_S, through the note's attack and its first stick-slip cycles, and the
whole second by regime and period.
"""

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from undertone.engine.kernels import _target
from undertone.engine.kernels import string_lanes as SL
from undertone.engine.studies import analysis as A

sys.path.insert(0, str(Path(__file__).parent))
import lane_width_run as W  # noqa: E402

HERE = Path(__file__).parent
EXACT_S = 0.05
# (NUMBA_CPU_NAME, lane width it must give): SSE2 only, and AVX2 + FMA.
TARGETS = (("x86-64", 2), ("haswell", 4))
x86_only = pytest.mark.skipif(not _target.numba_target()[0].startswith("x86_64"),
                              reason="the subprocess targets are x86-64 CPU names")


def _target_env(cpu: str) -> dict:
    env = dict(os.environ)
    env["NUMBA_CPU_NAME"] = cpu
    env["NUMBA_CPU_FEATURES"] = ""       # features from the name, not the host's
    return env


def test_width_is_read_from_numba_s_own_target():
    from numba.core.registry import cpu_target

    triple, name, feats = _target.numba_target()
    assert cpu_target.target_context.codegen().magic_tuple() == (triple, name, feats)
    bits, _ = _target.vector_bits(triple, name, feats)
    assert SL.LANES == bits // 64 >= 2


@x86_only
@pytest.mark.parametrize("cpu, bits, fma", [("x86-64", 128, False), ("haswell", 256, True),
                                            ("skylake-avx512", 512, True),
                                            ("x86-64-v4", 512, True)])
def test_register_width_and_fma_come_from_the_cpu_name(cpu, bits, fma):
    """With no feature list, LLVM's own view of the CPU decides (read from the code it
    emits); a full feature list (the host's) gives the same answer without asking."""
    triple = _target.numba_target()[0]
    assert _target._ask_llvm(triple, cpu, "") == (bits, fma)
    assert _target.vector_bits(triple, cpu, "") == (bits, fma)


def test_the_host_feature_list_decides_without_compiling():
    triple, name, feats = _target.numba_target()
    if os.environ.get("NUMBA_CPU_FEATURES") is not None:
        pytest.skip("the host's full feature list is overridden in this process")
    assert _target._from_flags(triple, feats) == _target._ask_llvm(triple, name, feats)


@pytest.fixture(scope="module")
def runs(tmp_path_factory):
    """The notes at this process's width, and at each subprocess target's."""
    out = {"native": W.run_all()}
    if not _target.numba_target()[0].startswith("x86_64"):
        return out
    for cpu, _ in TARGETS:
        path = tmp_path_factory.mktemp("width") / f"{cpu}.npz"
        proc = subprocess.run([sys.executable, str(HERE / "lane_width_run.py"), str(path)],
                              env=_target_env(cpu), capture_output=True, text=True, timeout=600)
        assert proc.returncode == 0, proc.stderr[-3000:]
        out[cpu] = dict(np.load(path))
    return out


@x86_only
@pytest.mark.parametrize("cpu, lanes", TARGETS)
def test_each_target_runs_at_its_own_width(runs, cpu, lanes):
    assert int(runs[cpu]["violin/lanes"]) == lanes


@x86_only
@pytest.mark.parametrize("cpu", [c for c, _ in TARGETS])
@pytest.mark.parametrize("case", [name for name, _ in W.CASES])
def test_same_bow_velocities_at_every_width(runs, cpu, case):
    exact = int(EXACT_S * W.FS)
    ref, other = runs["native"][f"{case}/vel"], runs[cpu][f"{case}/vel"]
    assert np.all(np.std(ref[:, :exact], axis=1) > 0.01)              # m/s: really bowed
    err = np.max(np.abs(ref[:, :exact] - other[:, :exact]), axis=1)
    assert np.all(err < 1e-9), err                                    # m/s


def _same_regimes(runs, cpu, case, keys) -> list:
    """Each key's regime and period here and on ``cpu``'s build: the same label, the
    periods within 0.1 cent. Returns the labels."""
    labels = []
    for i, key in enumerate(keys):
        f0 = 440.0 * 2.0 ** ((key - 69) / 12)
        found = [A.classify(r[f"{case}/vel"][i], r[f"{case}/stick"][i], W.FS, f0)
                 for r in (runs["native"], runs[cpu])]
        assert found[0].label == found[1].label, (key, found)
        cents = 1200 * np.log2(found[0].period_s / found[1].period_s)
        assert abs(cents) < 0.1, (key, cents)
        labels.append(found[0].label)
    return labels


@x86_only
@pytest.mark.parametrize("cpu", [c for c, _ in TARGETS])
@pytest.mark.parametrize("case, keys", W.CASES)
def test_same_regimes_and_pitches_at_every_width(runs, cpu, case, keys):
    labels = _same_regimes(runs, cpu, case, keys)
    if case == "kimura-octave":
        assert labels == ["ALF-2"]
    if case == "violin":
        assert labels == ["Helmholtz"] * 4


@x86_only
@pytest.mark.parametrize("cpu, lanes", TARGETS)
@pytest.mark.parametrize("case, keys", W.F32_CASES)
def test_float32_lanes_keep_regimes_and_pitches_at_every_width(runs, cpu, lanes, case, keys):
    """float32 lanes at twice each target's width (4 strings a chunk on SSE2, without FMA;
    8 on AVX2). Rounding differs in float32 between FMA and not, so the comparison is by
    regime and period, over the whole second."""
    assert int(runs[cpu][f"f32-{case}/lanes"]) == 2 * lanes
    labels = _same_regimes(runs, cpu, f"f32-{case}", keys)
    assert labels == (["ALF-2"] if case == "kimura-octave" else ["Helmholtz"] * 4)


@x86_only
def test_lanes_kernel_matches_the_one_string_kernel_at_width_2():
    """tests/test_lanes.py (every comparison of the lanes kernel with string_modal) on the
    SSE2 build, where a chunk is two strings and multiply-adds are not fused."""
    proc = subprocess.run([sys.executable, "-m", "pytest", "-q", "-p", "no:cacheprovider",
                           str(HERE / "test_lanes.py")], env=_target_env("x86-64"),
                          capture_output=True, text=True, timeout=900, cwd=HERE.parent)
    assert proc.returncode == 0, proc.stdout[-3000:]
    assert " passed" in proc.stdout and "failed" not in proc.stdout


@x86_only
def test_the_plugin_core_is_baked_at_its_own_cpu_s_width():
    """The native core's arrays are laid out in chunks of the width its kernels are
    compiled for, so build_core bakes in a process targeting that CPU whenever it
    differs from this one (an x86-64 core built here has chunks of 2; checked bit for
    bit against the SSE2 engine when this was written)."""
    from undertone.engine.adapters.plugin import native_core as NC

    assert NC._target_lanes("x86-64") == 2
    assert NC._target_lanes(NC.PORTABLE_CPU) == 4
    if os.environ.get("NUMBA_CPU_NAME") is None and os.environ.get("NUMBA_CPU_FEATURES") is None:
        assert NC._target_lanes("native") == SL.LANES
