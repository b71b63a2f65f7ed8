"""The modal pass of eight strings at once, written as explicit 8-wide vector code.

Why hand-written vectors: the pass updates every mode of every string and sums
two projections per string (bow-point velocity, bridge force). With the strings
in SIMD lanes (structure of arrays) those sums are per lane; numba's loop
vectorizer keeps such per-lane sums in memory, where every store may alias the
state, and the loop stays scalar (measured 4-5x slower than one string per
call). Emitting the loop as LLVM IR over ``<8 x double>`` keeps the sums in
registers and every operation packed (zmm on AVX-512, two ymm on AVX2).

Layout of one chunk (a row of ``lanes``, float64, C order): for each mode ``j``
``ROWS`` vectors of ``LANES`` values -- the two state rows (which one holds the
current displacement is the chunk's parity), then the recursion coefficients
``a`` and ``b``, the bow-point shape ``phi`` and the bridge weight ``w``. One
mode's data is contiguous, so the pass streams through memory once.
"""

from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

LANES = 8          # strings per chunk: one 512-bit vector of float64
GROUP = 4          # modes per loop trip, each with its own accumulators (hides FMA latency)
R_STATE0 = 0
R_STATE1 = 1
R_A = 2
R_B = 3
R_PHI = 4
R_W = 5
ROWS = 6
MODE_STRIDE = ROWS * LANES   # float64 values per mode


def _vector_tools(builder):
    """The 8-lane vector type, a pointer cast and a fused multiply-add, for one codegen."""
    vec = ir.VectorType(ir.DoubleType(), LANES)
    vptr = vec.as_pointer()
    fma_fn = cgutils.get_or_insert_function(
        builder.module, ir.FunctionType(vec, [vec, vec, vec]), f"llvm.fma.v{LANES}f64")

    def fma(a, b, c):
        return builder.call(fma_fn, [a, b, c])

    def at(base, off):
        return builder.bitcast(builder.gep(base, [off]), vptr)

    return vec, fma, at


@intrinsic
def modal_pass(typingctx, n_groups, lanes, x_off, par, lane_f, kick_off, acc_off):
    """One sample of ``n_groups * GROUP`` modes for the LANES strings of a chunk.

    ``lanes``: 2-D float64 (chunks, modes * MODE_STRIDE); ``x_off``: offset of
    the chunk's first value; ``par``: which state row is current (0/1).
    ``lane_f[kick_off : kick_off + LANES]`` is each string's pending friction
    kick (force gain times last sample's friction force), added to the current
    displacement along ``phi`` before the step. Writes the sums
    ``sum phi (q+ - q-)`` and ``sum w q+`` to ``lane_f[acc_off : acc_off + 2 LANES]``
    (``q+`` without this sample's friction), stores the kicked current state and
    ``q+`` in place of the old one. Padding modes have zero coefficients and stay 0.
    """
    sig = types.void(n_groups, lanes, x_off, par, lane_f, kick_off, acc_off)

    def codegen(context, builder, signature, args):
        n, x_arr, x_base, parity, f_arr, k_off, a_off = args
        i64 = ir.IntType(64)
        vec, fma, at = _vector_tools(builder)
        xd = context.make_array(signature.args[1])(context, builder, x_arr).data
        fd = context.make_array(signature.args[4])(context, builder, f_arr).data

        def const(v):
            return ir.Constant(i64, v)

        zero = ir.Constant(vec, [0.0] * LANES)
        sums = []
        for _ in range(2 * GROUP):
            slot = cgutils.alloca_once(builder, vec)    # promoted to a register by LLVM
            builder.store(zero, slot)
            sums.append(slot)
        kick = builder.load(at(fd, k_off), align=8)
        cur = builder.mul(parity, const(LANES))
        old = builder.mul(builder.sub(const(1), parity), const(LANES))
        with cgutils.for_range(builder, n) as loop:
            trip = builder.add(x_base, builder.mul(loop.index, const(GROUP * MODE_STRIDE)))
            for g in range(GROUP):
                mode = builder.add(trip, const(g * MODE_STRIDE))
                p_at = at(xd, builder.add(mode, cur))
                o_at = at(xd, builder.add(mode, old))
                p = builder.load(p_at, align=8)
                o = builder.load(o_at, align=8)
                a = builder.load(at(xd, builder.add(mode, const(R_A * LANES))), align=8)
                b = builder.load(at(xd, builder.add(mode, const(R_B * LANES))), align=8)
                phi = builder.load(at(xd, builder.add(mode, const(R_PHI * LANES))), align=8)
                w = builder.load(at(xd, builder.add(mode, const(R_W * LANES))), align=8)
                p = fma(kick, phi, p)
                t = fma(a, p, builder.fneg(builder.fmul(b, o)))
                sv, sb = sums[2 * g], sums[2 * g + 1]
                builder.store(fma(phi, builder.fsub(t, o), builder.load(sv)), sv)
                builder.store(fma(w, t, builder.load(sb)), sb)
                builder.store(p, p_at, align=8)
                builder.store(t, o_at, align=8)
        vsum = builder.load(sums[0])
        bsum = builder.load(sums[1])
        for g in range(1, GROUP):
            vsum = builder.fadd(vsum, builder.load(sums[2 * g]))
            bsum = builder.fadd(bsum, builder.load(sums[2 * g + 1]))
        builder.store(vsum, at(fd, a_off), align=8)
        builder.store(bsum, at(fd, builder.add(a_off, const(LANES))), align=8)
        return context.get_dummy_value()

    return sig, codegen


# --- the body bank of eight strings --------------------------------------------------
B_B0, B_B1, B_B2, B_A1, B_A2, B_S0, B_S1 = range(7)
BODY_ROWS = 7                       # per resonator: b0 b1 b2 a1 a2, then the two states
BODY_STRIDE = BODY_ROWS * LANES


@intrinsic
def body_pass(typingctx, n_res, body_lanes, b_off, lane_f, in_off, direct_off, out_off):
    """The parallel body resonators (transposed direct form II) of a chunk's strings.

    ``body_lanes[b_off + r * BODY_STRIDE + row * LANES + lane]`` holds resonator
    ``r``'s coefficients and state; input: the bridge forces at
    ``lane_f[in_off:]``; output ``direct * bridge + sum of resonators`` at
    ``lane_f[out_off:]`` (LANES values each).
    """
    sig = types.void(n_res, body_lanes, b_off, lane_f, in_off, direct_off, out_off)

    def codegen(context, builder, signature, args):
        n, b_arr, b_base, f_arr, i_off, d_off, o_off = args
        i64 = ir.IntType(64)
        vec, fma, at = _vector_tools(builder)
        bd = context.make_array(signature.args[1])(context, builder, b_arr).data
        fd = context.make_array(signature.args[3])(context, builder, f_arr).data

        x = builder.load(at(fd, i_off), align=8)
        total = cgutils.alloca_once(builder, vec)
        builder.store(builder.fmul(builder.load(at(fd, d_off), align=8), x), total)
        with cgutils.for_range(builder, n) as loop:
            r = builder.add(b_base, builder.mul(loop.index, ir.Constant(i64, BODY_STRIDE)))

            def row(k):
                return at(bd, builder.add(r, ir.Constant(i64, k * LANES)))
            b0, b1, b2 = (builder.load(row(k), align=8) for k in (B_B0, B_B1, B_B2))
            a1, a2 = (builder.load(row(k), align=8) for k in (B_A1, B_A2))
            s0 = builder.load(row(B_S0), align=8)
            s1 = builder.load(row(B_S1), align=8)
            y = fma(b0, x, s0)
            builder.store(fma(b1, x, builder.fsub(s1, builder.fmul(a1, y))), row(B_S0), align=8)
            builder.store(builder.fsub(builder.fmul(b2, x), builder.fmul(a2, y)), row(B_S1),
                          align=8)
            builder.store(builder.fadd(builder.load(total), y), total)
        builder.store(builder.load(total), at(fd, o_off), align=8)
        return context.get_dummy_value()

    return sig, codegen
