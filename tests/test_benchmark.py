"""The benchmark's own measurements are sane (not its speed)."""

import pathlib

import numpy as np

from undertone.engine.studies import benchmark as B
from undertone.engine.kernels import string_lanes as SL


def test_polyphony_search_returns_a_count_measured_under_the_bound():
    r = B.polyphony_ceiling(128, seconds=0.1, repeats=3, limit=12)
    n = r["ceiling"]
    assert 1 <= n <= 12
    m = r["tried"][n]
    assert m["voices"] == n and m["sounding"] == n        # the voices really played
    assert m["p99_fraction"] < B.CEILING_FRACTION
    assert m["p99_us"] < B.CEILING_FRACTION * m["period_us"]
    # the judged p99 is the median of the runs' own p99s
    runs = sorted(m["p99_us_runs"])
    assert len(runs) == 3 and m["p99_us"] == runs[1]
    # every count above the answer that was tried failed the bound (or exceeded the limit)
    for k, t in r["tried"].items():
        if k > n:
            assert t["p99_fraction"] >= B.CEILING_FRACTION


def test_block_times_scale_with_the_voice_count():
    # The engine advances strings LANES at a time, so the work grows per chunk of
    # LANES voices: four chunks must cost well over twice one chunk.
    # Three interleaved runs of each on one engine, the fastest median of each compared:
    # a single 0.2 s run on a shared VM once read one chunk 40 % slow (97.8 us against
    # 229.6 us for four chunks, in a CI run of 2026-12-17).
    engines = {n: B.poly_engine(n, 256) for n in (SL.LANES, 4 * SL.LANES)}
    runs = {n: [] for n in engines}
    for _ in range(3):
        for n, eng in engines.items():
            runs[n].append(B.block_times(n, 256, seconds=0.2, engine=eng))
    one, four = (min(runs[n], key=lambda r: r["p50_us"]) for n in engines)
    assert one["sounding"] == SL.LANES and four["sounding"] == 4 * SL.LANES
    assert four["p50_us"] > 2.5 * one["p50_us"]
    assert one["period_us"] == np.float64(256 / 48000 * 1e6)


def test_per_voice_cost_reports_consistent_units():
    r = B.per_voice_cost("violin-g", 48000.0, seconds=0.1, repeats=2)
    assert r["modes"] > 50
    assert r["ns_per_sample_min"] <= r["ns_per_sample"] <= r["ns_per_sample_max"]
    assert r["real_time_factor"] == 1e9 / (r["ns_per_sample"] * 48000.0)


def test_memory_is_counted_per_voice():
    eng = B.poly_engine(4, 128)
    m = B.memory_bytes(eng)
    assert m["voices"] == 4 and m["bytes_per_voice"] * 4 <= m["bytes"]
    bigger = B.memory_bytes(B.poly_engine(8, 128))
    assert bigger["bytes"] > m["bytes"]


def test_parallel_cores_is_a_core_count_the_machine_can_have():
    # The two processes really ran at the same time (their busy intervals overlap),
    # and two processes do at least one core's work. The upper bound guards the
    # formula: a pair run faster than every solo run bounds the solo time, so the
    # figure cannot pass two cores on noise alone.
    par = B.parallel_cores(loops=3_000_000, repeats=3)
    assert par["overlap_s"] > 0.5 * par["solo_s"], par
    assert 0.8 <= par["cores"] <= 2.2, par


def test_a_cold_start_probe_removes_its_numba_cache(monkeypatch, tmp_path):
    # The probe itself is replaced (a real cold start compiles for many seconds): what
    # is checked is that each run's temporary cache directory is gone afterwards,
    # also when the probe fails.
    import subprocess
    import tempfile
    made = []
    mkdtemp = tempfile.mkdtemp

    def recording_mkdtemp(*args, **kwargs):
        made.append(mkdtemp(*args, dir=tmp_path, **kwargs))
        return made[-1]

    def probe(args, env, **kwargs):
        assert env["NUMBA_CACHE_DIR"] == made[-1]
        with open(f"{made[-1]}/index", "w") as f:       # numba would write here
            f.write("x")
        return subprocess.CompletedProcess(args, 0, "first-block\n" if len(made) < 3 else "",
                                           "")

    monkeypatch.setattr(B.tempfile, "mkdtemp", recording_mkdtemp)
    monkeypatch.setattr(B.subprocess, "run", probe)
    assert B.start_up_s(repeats=2, cold=True)["repeats"] == 2
    try:
        B.start_up_s(repeats=1, cold=True)
    except RuntimeError:
        pass
    else:
        raise AssertionError("a failed probe must raise")
    assert len(made) == 3 and not any(pathlib.Path(d).exists() for d in made)
