"""The modal pass of a chunk of strings at once, written as explicit vector code.

Why hand-written vectors: the pass updates every mode of every string and sums
two projections per string (bow-point velocity, bridge force). With the strings
in SIMD lanes (structure of arrays) those sums are per lane; numba's loop
vectorizer keeps such per-lane sums in memory, where every store may alias the
state, and the loop stays scalar (measured 4-5x slower than one string per
call). Emitting the loop as LLVM IR over ``<L x double>`` keeps the sums in
registers and every operation packed.

The chunk width ``L`` (strings per chunk) follows the modal data's precision
and the target's vector registers (``_target``): ``LANES`` float64 strings (8
on AVX-512, 4 on AVX2, 2 on SSE2 and NEON) or ``LANES32`` float32 strings,
twice as many. The ``lanes`` array's dtype carries the choice into the
compiled code (``lanes_of``), so float64 and float32 engines are two numba
specialisations that can live in one process, each cached under its own
signature. Everything else of a chunk (``lane_f``, the bow, the body) is
float64 at either width.

Layout of one chunk (a row of ``lanes``, C order): for each mode ``j`` ``ROWS``
vectors of ``L`` values:

* float64, the two-step recursion q+ = a q - b q-: the two state rows (which
  one holds the current displacement is the chunk's parity), then ``a``, ``b``;
* float32, the difference form d+ = d - g d - c q, q+ = q + d+ (state q and
  d = q - q-; g = 1 - b, c = 1 + b - a): in float32 the two-step form resolves
  only cents at low partials (2.4 c per ulp at 50 Hz and 48 kHz, 38 c at
  192 kHz), the difference form 1e-4 c (docs/plans/issue14.md section 2). Rows
  q, d, g, c; no parity.

then the bow-point shape ``phi`` and the bridge weight ``w``. One mode's data is
contiguous, so the pass streams through memory once.
"""

import numpy as np
from llvmlite import ir
from numba import types
from numba.core import cgutils
from numba.extending import intrinsic

from . import _target
from . import string_modal as S
from .lanes_layout import *  # noqa: F401,F403  (the layout: one definition, numba-free)

LANES = _target.lane_width(8)    # float64 strings per chunk: one vector register
LANES32 = _target.lane_width(4)  # float32 strings per chunk
HAS_FMA = _target.has_fma()     # else a*b + c as two roundings (no libm fma() per lane)


def width_of(dtype) -> int:
    """Strings per chunk for modal data of ``dtype`` (float64 or float32)."""
    dtype = np.dtype(dtype)
    if dtype == np.float64:
        return LANES
    if dtype == np.float32:
        return LANES32
    raise ValueError(f"modal lanes dtype {dtype} is not allowed; use float64 or float32")


def _width(array_type) -> int:
    return LANES32 if array_type.dtype == types.float32 else LANES


def _single(array_type) -> bool:
    return array_type.dtype == types.float32


@intrinsic
def lanes_of(typingctx, lanes):
    """The chunk width of a ``lanes`` array, a compile-time constant."""
    width = _width(lanes)

    def codegen(context, builder, signature, args):
        return ir.Constant(ir.IntType(64), width)

    return types.int64(lanes), codegen


@intrinsic
def is_single(typingctx, lanes):
    """True for float32 modal data (the difference form), a compile-time constant."""
    single = _single(lanes)

    def codegen(context, builder, signature, args):
        return ir.Constant(ir.IntType(1), int(single))

    return types.boolean(lanes), codegen





def _vector_tools(builder, width, elem=None):
    """The ``width``-wide vector type (of ``elem``, default double), a pointer cast and
    a multiply-add, for one codegen.

    The multiply-add is fused where the target has FMA; elsewhere ``llvm.fma``
    would become one libm call per lane, so it is a multiply and an add, which is
    also what the one-string kernel's contracted arithmetic gives there.
    """
    elem = elem or ir.DoubleType()
    vec = ir.VectorType(elem, width)
    vptr = vec.as_pointer()
    if HAS_FMA:
        fma_fn = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(vec, [vec, vec, vec]),
            f"llvm.fma.v{width}{_suffix(elem)}")

        def fma(a, b, c):
            return builder.call(fma_fn, [a, b, c])
    else:
        def fma(a, b, c):
            return builder.fadd(builder.fmul(a, b), c)

    def at(base, off):
        return builder.bitcast(builder.gep(base, [off]), vptr)

    return vec, fma, at


def _suffix(elem) -> str:
    return "f32" if isinstance(elem, ir.FloatType) else "f64"


def _unary(builder, vec, name):
    """A one-operand LLVM vector intrinsic (``fabs``, ``sqrt``) as a call maker."""
    fn = cgutils.get_or_insert_function(builder.module, ir.FunctionType(vec, [vec]),
                                        f"llvm.{name}.v{vec.count}{_suffix(vec.element)}")
    return lambda x: builder.call(fn, [x])


def _columns(builder, at, data, off, width):
    """Pointer to, and load of, quantity ``q``'s ``width`` values in a chunk's ``lane_f`` row."""
    def ptr(q):
        return at(data, builder.add(off, ir.Constant(ir.IntType(64), q * width)))

    def load(q):
        return builder.load(ptr(q), align=8)

    return ptr, load


def _splat(vec, x):
    return ir.Constant(vec, [x] * vec.count)


def _any(builder, mask):
    """1 (i1) if any lane of ``mask`` is set."""
    fn = cgutils.get_or_insert_function(
        builder.module, ir.FunctionType(ir.IntType(1), [mask.type]),
        f"llvm.vector.reduce.or.v{mask.type.count}i1")
    return builder.call(fn, [mask])


@intrinsic
def modal_pass(typingctx, n_groups, lanes, x_off, par, lane_f, kick_off, acc_off):
    """One sample of ``n_groups * GROUP`` modes for the L strings of a chunk.

    ``lanes``: 2-D (chunks, modes * mode_stride(L)), float64 or float32; ``x_off``:
    offset of the chunk's first value; ``par``: which state row is current (0/1,
    float64 only). ``lane_f[kick_off : kick_off + L]`` is each string's pending
    friction kick (force gain times last sample's friction force), added to the
    current displacement along ``phi`` before the step. Writes the sums
    ``sum phi (q+ - q-)`` and ``sum w q+`` (float64) to
    ``lane_f[acc_off : acc_off + 2 L]`` (``q+`` without this sample's friction) and
    stores the new state. Padding modes have zero coefficients and stay 0.
    """
    sig = types.void(n_groups, lanes, x_off, par, lane_f, kick_off, acc_off)
    width, single = _width(lanes), _single(lanes)

    def codegen(context, builder, signature, args):
        n, x_arr, x_base, parity, f_arr, k_off, a_off = args
        i64 = ir.IntType(64)
        vec, fma, at = _vector_tools(builder, width, ir.FloatType() if single else None)
        vec64, _, at64 = _vector_tools(builder, width)
        xd = context.make_array(signature.args[1])(context, builder, x_arr).data
        fd = context.make_array(signature.args[4])(context, builder, f_arr).data
        align = 4 if single else 8

        def const(v):
            return ir.Constant(i64, v)

        stride = mode_stride(width)
        sums = []
        for _ in range(2 * GROUP):
            slot = cgutils.alloca_once(builder, vec)    # promoted to a register by LLVM
            builder.store(_splat(vec, 0.0), slot)
            sums.append(slot)
        kick = builder.load(at64(fd, k_off), align=8)
        if single:
            # A fading bow force (its one-pole smoother only approaches 0) keeps kicking:
            # kick x phi of a mode near a node of the bow point lands below float32's
            # normal range every sample, and the tick's flush cannot keep up.
            kick = builder.fptrunc(kick, vec)
            fabs = _unary(builder, vec, "fabs")
            tiny = builder.fcmp_ordered("<", fabs(kick), _splat(vec, KICK_FLOOR32_N))
            kick = builder.select(tiny, _splat(vec, 0.0), kick)
        cur = builder.mul(parity, const(width))
        old = builder.mul(builder.sub(const(1), parity), const(width))
        with cgutils.for_range(builder, n) as loop:
            trip = builder.add(x_base, builder.mul(loop.index, const(GROUP * stride)))
            for g in range(GROUP):
                mode = builder.add(trip, const(g * stride))

                def row(r):
                    return at(xd, builder.add(mode, const(r * width)))
                phi = builder.load(row(R_PHI), align=align)
                w = builder.load(row(R_W), align=align)
                sv, sb = sums[2 * g], sums[2 * g + 1]
                if single:
                    # Difference form: the kick moves q and d alike (q- is unchanged).
                    q_at, d_at = row(R_STATE0), row(R_STATE1)
                    q = fma(kick, phi, builder.load(q_at, align=4))
                    d = fma(kick, phi, builder.load(d_at, align=4))
                    gd = builder.load(row(R_A), align=4)
                    cq = builder.load(row(R_B), align=4)
                    dn = builder.fsub(d, fma(gd, d, builder.fmul(cq, q)))
                    qn = builder.fadd(q, dn)
                    builder.store(fma(phi, builder.fadd(dn, d), builder.load(sv)), sv)
                    builder.store(fma(w, qn, builder.load(sb)), sb)
                    builder.store(qn, q_at, align=4)
                    builder.store(dn, d_at, align=4)
                    continue
                p_at = at(xd, builder.add(mode, cur))
                o_at = at(xd, builder.add(mode, old))
                p = builder.load(p_at, align=8)
                o = builder.load(o_at, align=8)
                a = builder.load(row(R_A), align=8)
                b = builder.load(row(R_B), align=8)
                p = fma(kick, phi, p)
                t = fma(a, p, builder.fneg(builder.fmul(b, o)))
                builder.store(fma(phi, builder.fsub(t, o), builder.load(sv)), sv)
                builder.store(fma(w, t, builder.load(sb)), sb)
                builder.store(p, p_at, align=8)
                builder.store(t, o_at, align=8)
        vsum = builder.load(sums[0])
        bsum = builder.load(sums[1])
        for g in range(1, GROUP):
            vsum = builder.fadd(vsum, builder.load(sums[2 * g]))
            bsum = builder.fadd(bsum, builder.load(sums[2 * g + 1]))
        if single:
            vsum, bsum = builder.fpext(vsum, vec64), builder.fpext(bsum, vec64)
        builder.store(vsum, at64(fd, a_off), align=8)
        builder.store(bsum, at64(fd, builder.add(a_off, const(width))), align=8)
        return context.get_dummy_value()

    return sig, codegen




@intrinsic
def body_pass(typingctx, lanes, n_res, body_lanes, b_off, lane_f, in_off, direct_off, out_off):
    """The parallel body resonators (transposed direct form II) of a chunk's strings.

    ``body_lanes[b_off + r * body_stride(L) + row * L + lane]`` holds resonator
    ``r``'s coefficients and state; input: the bridge forces at
    ``lane_f[in_off:]``; output ``direct * bridge + sum of resonators`` at
    ``lane_f[out_off:]`` (L values each; ``lanes`` gives L).
    """
    sig = types.void(lanes, n_res, body_lanes, b_off, lane_f, in_off, direct_off, out_off)
    width = _width(lanes)

    def codegen(context, builder, signature, args):
        _, n, b_arr, b_base, f_arr, i_off, d_off, o_off = args
        i64 = ir.IntType(64)
        vec, fma, at = _vector_tools(builder, width)
        bd = context.make_array(signature.args[2])(context, builder, b_arr).data
        fd = context.make_array(signature.args[4])(context, builder, f_arr).data

        x = builder.load(at(fd, i_off), align=8)
        total = cgutils.alloca_once(builder, vec)
        builder.store(builder.fmul(builder.load(at(fd, d_off), align=8), x), total)
        with cgutils.for_range(builder, n) as loop:
            r = builder.add(b_base, builder.mul(loop.index, ir.Constant(i64, body_stride(width))))

            def row(k):
                return at(bd, builder.add(r, ir.Constant(i64, k * width)))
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


# --- controls and bow of a chunk's strings ------------------------------------------------
@intrinsic
def smooth_pass(typingctx, lanes, lane_f, f_off):
    """One sample of control smoothing for a chunk: ctl += alpha (tgt - ctl), or
    ctl = tgt within ``string_modal.CTL_SNAP`` of it.

    Multiply then add, not fused, so each lane rounds as ``string_modal`` does.
    """
    sig = types.void(lanes, lane_f, f_off)
    width = _width(lanes)

    def codegen(context, builder, signature, args):
        _, f_arr, off = args
        vec, _, at = _vector_tools(builder, width)
        fabs = _unary(builder, vec, "fabs")
        fd = context.make_array(signature.args[1])(context, builder, f_arr).data
        ptr, load = _columns(builder, at, fd, off, width)
        for k in range(S.N_CTL):
            c_at = ptr(LF_CTL + k)
            t, a = load(LF_TGT + k), load(LF_ALPHA + k)
            c = builder.load(c_at, align=8)
            d = builder.fsub(t, c)
            near = builder.fcmp_ordered("<", fabs(d), _splat(vec, S.CTL_SNAP))
            builder.store(builder.select(near, t, builder.fadd(c, builder.fmul(a, d))), c_at,
                          align=8)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def bow_pass(typingctx, lanes, lane_f, f_off):
    """The friction solve of a chunk's strings for one sample, hyperbolic law, L-wide.

    ``string_modal.friction_force`` with its branches as selects (same operations
    in the same order, so each lane matches it): the stick and slip forces are
    both computed and the stick state picks one. Reads the history velocity,
    controls and per-string constants in ``lane_f`` (layout above); writes the
    kick, the bridge force, the bow-point velocity and the stick / slip states
    of the lanes marked in LF_SOLVE; the others keep their values (bridge force
    0). First it shifts every lane's history (the solve's inputs, the last stick
    state and kick) one sample back, so that the events of this sample can be
    located from it. Marks LF_EVENT where a solved lane's stick state changed and
    returns 1 if any did. Strings on the exponential law are solved after this
    by the scalar routine.
    """
    sig = types.int64(lanes, lane_f, f_off)
    width = _width(lanes)

    def codegen(context, builder, signature, args):
        _, f_arr, off = args
        vec, _, at = _vector_tools(builder, width)
        fd = context.make_array(signature.args[1])(context, builder, f_arr).data
        sqrt, fabs = _unary(builder, vec, "sqrt"), _unary(builder, vec, "fabs")
        ptr, load = _columns(builder, at, fd, off, width)

        def splat(x):
            return _splat(vec, x)

        def lt(a, b):
            return builder.fcmp_ordered("<", a, b)

        fmul, fadd, fsub, sel = builder.fmul, builder.fadd, builder.fsub, builder.select
        zero, one = splat(0.0), splat(1.0)
        vfree = load(LF_VH)
        contact = load(LF_CTL + S.K_CONTACT)
        contact = sel(lt(zero, contact), contact, zero)          # max(contact, 0)
        contact = sel(lt(contact, one), contact, one)            # min(.., 1)
        force = fmul(load(LF_CTL + S.K_FORCE), contact)
        dv = fsub(vfree, load(LF_CTL + S.K_SPEED))
        y, mus, mud, v0 = load(LF_Y), load(LF_MUS), load(LF_MUD), load(LF_V0)
        builder.store(dv, ptr(LF_DV0), align=8)
        builder.store(force, ptr(LF_FN0), align=8)
        active = builder.and_(lt(zero, force), lt(zero, y))
        a = fmul(y, force)
        w = fabs(dv)
        sign = sel(builder.fcmp_ordered(">=", dv, zero), one, splat(-1.0))
        dmu = fsub(mus, mud)
        can_stick = builder.fcmp_ordered("<=", w, fmul(a, mus))
        p = fsub(w, fmul(a, mud))
        pv = fadd(p, v0)
        disc = fsub(fmul(pv, pv), fmul(fmul(fmul(splat(4.0), v0), a), dmu))
        has_root = builder.fcmp_ordered(">=", disc, zero)
        root = sqrt(sel(has_root, disc, zero))
        x = fmul(splat(0.5), fadd(fsub(p, v0), root))
        slip_ok = builder.and_(has_root, lt(zero, x))
        x = sel(slip_ok, x, zero)
        mu = fadd(mud, builder.fdiv(fmul(dmu, v0), fadd(v0, x)))
        was_slipping = lt(zero, load(LF_SLIP))
        stick = builder.and_(can_stick, builder.not_(builder.and_(was_slipping, slip_ok)))
        f_stick = builder.fdiv(builder.fneg(dv), y)
        f_slip = fmul(fmul(builder.fneg(sign), mu), force)
        f = sel(active, sel(stick, f_stick, f_slip), zero)
        on = lt(zero, load(LF_SOLVE))
        stick_now = builder.and_(active, stick)
        slip_now = builder.and_(active, builder.not_(stick))
        released = builder.and_(lt(zero, load(LF_STICK1)), slip_now)
        captured = builder.and_(was_slipping, stick_now)
        event = builder.and_(on, builder.or_(released, captured))

        def keep(col, new):
            builder.store(sel(on, new, load(col)), ptr(col), align=8)

        keep(LF_KICK, f)
        keep(LF_VEL, fadd(vfree, fmul(y, f)))
        keep(LF_STICK, sel(stick_now, one, zero))
        keep(LF_SLIP, sel(slip_now, one, zero))
        builder.store(sel(event, one, zero), ptr(LF_EVENT), align=8)
        bridge = fadd(load(LF_BR), fmul(f, load(LF_SWPHI)))
        builder.store(sel(on, bridge, zero), ptr(LF_BRIDGE), align=8)
        return builder.zext(_any(builder, event), ir.IntType(64))

    return sig, codegen


@intrinsic
def fir_pass(typingctx, lanes, n_taps, lane_f, f_off, pos):
    """The history velocity of a chunk's strings: VH = VF - sum_m>=1 tap_m hist_(n-m).

    Each lane's taps (its string's P_FIR0 row, copied to LF_TAPS: a stiff string's
    differ from a flexible one's) times its F / Z0 from the ring in ``lane_f``
    (LF_HIST, written twice so taps read one run backwards from pos + n_taps - 1).
    Multiply then add, in ``string_modal.fir_velocity``'s order: four partial sums
    (taps 1-4, 5-8, ... one into each), the remainder into the first, then
    (s0 + s1) + (s2 + s3), so the add chain is a quarter as long.
    """
    sig = types.void(lanes, n_taps, lane_f, f_off, pos)
    width = _width(lanes)

    def codegen(context, builder, signature, args):
        _, n, f_arr, off, ring_pos = args
        i64 = ir.IntType(64)
        vec, _, at = _vector_tools(builder, width)
        fd = context.make_array(signature.args[2])(context, builder, f_arr).data
        lanes_c = ir.Constant(i64, width)
        top = builder.add(ring_pos, n)
        accs = []
        for _ in range(4):
            acc = cgutils.alloca_once(builder, vec)       # promoted to a register by LLVM
            builder.store(_splat(vec, 0.0), acc)
            accs.append(acc)

        def add_tap(acc, m):
            tap_at = at(fd, builder.add(off, builder.mul(
                builder.add(ir.Constant(i64, LF_TAPS), m), lanes_c)))
            slot = builder.sub(top, m)
            h_at = at(fd, builder.add(off, builder.mul(
                builder.add(ir.Constant(i64, LF_HIST), slot), lanes_c)))
            prod = builder.fmul(builder.load(tap_at, align=8), builder.load(h_at, align=8))
            builder.store(builder.fadd(builder.load(acc), prod), acc)

        last = builder.sub(n, ir.Constant(i64, 1))             # taps 1 .. n - 1
        quads = builder.sdiv(last, ir.Constant(i64, 4))
        with cgutils.for_range(builder, quads) as loop:
            first = builder.add(builder.mul(loop.index, ir.Constant(i64, 4)), ir.Constant(i64, 1))
            for g in range(4):
                add_tap(accs[g], builder.add(first, ir.Constant(i64, g)))
        done = builder.mul(quads, ir.Constant(i64, 4))
        with cgutils.for_range(builder, builder.sub(last, done)) as loop:
            add_tap(accs[0], builder.add(builder.add(done, loop.index), ir.Constant(i64, 1)))
        s01 = builder.fadd(builder.load(accs[0]), builder.load(accs[1]))
        s23 = builder.fadd(builder.load(accs[2]), builder.load(accs[3]))
        total = builder.fadd(s01, s23)
        ptr, load = _columns(builder, at, fd, off, width)
        builder.store(builder.fsub(load(LF_VF), total), ptr(LF_VH), align=8)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def push_pass(typingctx, lanes, lane_f, f_off, pos, n_taps):
    """The end of a sample: every lane's kick into the FIR ring as F / Z0 at ``pos``
    (and pos + n_taps), and the history one sample back (the solve's inputs, the
    stick state, the kick), as string_modal.process_block does per string."""
    sig = types.void(lanes, lane_f, f_off, pos, n_taps)
    width = _width(lanes)

    def codegen(context, builder, signature, args):
        _, f_arr, off, ring_pos, n = args
        i64 = ir.IntType(64)
        _, _, at = _vector_tools(builder, width)
        fd = context.make_array(signature.args[1])(context, builder, f_arr).data
        ptr, load = _columns(builder, at, fd, off, width)
        value = builder.fmul(load(LF_KICK), load(LF_INV_Z0))
        for slot in (ring_pos, builder.add(ring_pos, n)):
            h_at = at(fd, builder.add(off, builder.mul(
                builder.add(ir.Constant(i64, LF_HIST), slot), ir.Constant(i64, width))))
            builder.store(value, h_at, align=8)
        for dst, src_col in ((LF_DV2, LF_DV1), (LF_DV1, LF_DV0), (LF_Y2, LF_Y1), (LF_Y1, LF_Y),
                             (LF_FN2, LF_FN1), (LF_FN1, LF_FN0), (LF_STICK1, LF_STICK),
                             (LF_FPREV, LF_KICK)):
            builder.store(load(src_col), ptr(dst), align=8)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def flush_pass(typingctx, n_groups, lanes, x_off, n_res, body_lanes, b_off):
    """Flush modal and body states below the denormal floor to zero, all lanes of a
    chunk (DENORMAL_FLOOR, or DENORMAL_FLOOR32 for float32 modal states).

    Done at the control tick, as ``string_modal`` does per string: a decaying
    string's states would otherwise go subnormal, ~100x slower to compute.
    """
    sig = types.void(n_groups, lanes, x_off, n_res, body_lanes, b_off)
    width, single = _width(lanes), _single(lanes)

    def codegen(context, builder, signature, args):
        n, x_arr, x_base, nr, b_arr, b_base = args
        i64 = ir.IntType(64)

        def flush(data, base, index, stride, rows, elem, floor_value):
            vec, _, at = _vector_tools(builder, width, elem)
            fabs = _unary(builder, vec, "fabs")
            floor, zero = _splat(vec, floor_value), _splat(vec, 0.0)
            align = 8 if elem is None else 4
            first = builder.add(base, builder.mul(index, ir.Constant(i64, stride)))
            for row in rows:
                p = at(data, builder.add(first, ir.Constant(i64, row * width)))
                x = builder.load(p, align=align)
                tiny = builder.fcmp_ordered("<", fabs(x), floor)
                builder.store(builder.select(tiny, zero, x), p, align=align)

        xd = context.make_array(signature.args[1])(context, builder, x_arr).data
        modes = builder.mul(n, ir.Constant(i64, GROUP))
        elem, floor = (ir.FloatType(), DENORMAL_FLOOR32) if single else (None, S.DENORMAL_FLOOR)
        with cgutils.for_range(builder, modes) as loop:
            flush(xd, x_base, loop.index, mode_stride(width), (R_STATE0, R_STATE1), elem, floor)
        bd = context.make_array(signature.args[4])(context, builder, b_arr).data
        with cgutils.for_range(builder, nr) as loop:
            flush(bd, b_base, loop.index, body_stride(width), (B_S0, B_S1), None,
                  S.DENORMAL_FLOOR)
        return context.get_dummy_value()

    return sig, codegen


@intrinsic
def output_pass(typingctx, lanes, lane_f, f_off, bridge_scale, body_scale):
    """Gain, output and peak of a chunk's strings for one sample, L-wide.

    For each sounding lane: gain += GAIN_ALPHA (target - gain); the bridge and
    body outputs gain * scale * signal; they are added, lane by lane in order, to
    the running mixes the caller put in ``LF_MIX`` and ``LF_MIX + 1`` (so the mix
    is summed in voice order whatever the chunk width), and the lane's peak rises.
    Returns 1 and changes nothing when a sounding lane needs the scalar path: an
    output above the soft limiter's knee (tanh), or a broken state (|bridge| or
    |body output| not below STATE_LIMIT, NaN included); else 0.
    """
    sig = types.int64(lanes, lane_f, f_off, bridge_scale, body_scale)
    width = _width(lanes)

    def codegen(context, builder, signature, args):
        _, f_arr, off, bscale, yscale = args
        i64 = ir.IntType(64)
        vec, _, at = _vector_tools(builder, width)
        fd = context.make_array(signature.args[1])(context, builder, f_arr).data
        fabs = _unary(builder, vec, "fabs")
        ptr, load = _columns(builder, at, fd, off, width)
        add_fn = cgutils.get_or_insert_function(
            builder.module, ir.FunctionType(ir.DoubleType(), [ir.DoubleType(), vec]),
            f"llvm.vector.reduce.fadd.v{width}f64")

        def splat_of(x):
            v = ir.Constant(vec, ir.Undefined)
            for k in range(width):
                v = builder.insert_element(v, x, ir.Constant(ir.IntType(32), k))
            return v

        def splat(x):
            return _splat(vec, x)

        fmul, fadd, fsub, sel = builder.fmul, builder.fadd, builder.fsub, builder.select
        zero = splat(0.0)
        on = builder.fcmp_ordered("<", zero, load(LF_ON))
        bridge, yb = load(LF_BRIDGE), load(LF_YB)
        gain = load(LF_GAIN)
        gain = fadd(gain, fmul(splat(S.GAIN_ALPHA), fsub(load(LF_GAIN_TGT), gain)))
        ob = fmul(fmul(gain, splat_of(bscale)), bridge)
        oy = fmul(fmul(gain, splat_of(yscale)), yb)
        aob, aoy = fabs(ob), fabs(oy)
        limit = splat(S.STATE_LIMIT)
        knee = splat(S.LIMIT_KNEE)
        healthy = builder.and_(
            builder.and_(builder.fcmp_ordered("<", fabs(bridge), limit),
                         builder.fcmp_ordered("<", fabs(yb), limit)),
            builder.and_(builder.fcmp_ordered("<=", aob, knee),
                         builder.fcmp_ordered("<=", aoy, knee)))
        scalar = _any(builder, builder.and_(on, builder.not_(healthy)))
        with builder.if_else(scalar) as (then, otherwise):
            with then:
                pass
            with otherwise:
                builder.store(sel(on, gain, load(LF_GAIN)), ptr(LF_GAIN), align=8)
                peak = load(LF_PEAK)
                big = sel(builder.fcmp_ordered(">", aob, aoy), aob, aoy)
                builder.store(sel(builder.and_(on, builder.fcmp_ordered(">", big, peak)),
                                  big, peak), ptr(LF_PEAK), align=8)
                mix = builder.bitcast(
                    builder.gep(fd, [builder.add(off, ir.Constant(i64, LF_MIX * width))]),
                    ir.DoubleType().as_pointer())
                sb = builder.call(add_fn, [builder.load(mix), sel(on, ob, zero)])
                mix_y = builder.gep(mix, [ir.Constant(i64, 1)])
                sy = builder.call(add_fn, [builder.load(mix_y), sel(on, oy, zero)])
                builder.store(sb, mix)
                builder.store(sy, mix_y)
        return builder.zext(scalar, i64)

    return sig, codegen
