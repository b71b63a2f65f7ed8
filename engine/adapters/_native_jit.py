"""numba plumbing for callbacks that never touch Python: intrinsics and C entry points.

* intrinsics for the audio thread: call a C function given its raw address
  (``call_ptr_ptr_u32``, ``call_u32_ptr``, ``call_i32_ptr_ptr_u32``, ``call_u64``),
  turn an integer into a ``void*`` (``voidptr``), and memory fences. Raw
  addresses live in an int64 state array rather than as ctypes function objects
  in the kernel's globals, because numba's ``cache=True`` refuses functions that
  reference ctypes objects ("dynamic globals"); an address passed as data keeps
  the kernel cacheable (shared/REALTIME.md).
* :class:`CEntryPoint` -- a C-ABI entry (``int f(uint32_t, void*)`` and the like)
  in front of an ``@njit`` function. ``numba.cfunc`` would give one too, but its
  wrapper always carries an error branch that calls ``numba_gil_ensure`` and
  ``PyErr_WriteUnraisable`` (numba/core/cpu.py, ``create_cfunc_wrapper``): dead
  code for a kernel that cannot raise, yet code that takes the GIL if it ever
  ran. Our entry is the same call with the same calling convention (built by
  numba's own ``call_conv``) minus that branch, so the compiled callback contains
  no call into the Python C API at all -- tests/test_realtime_jack.py checks the
  IR for it. The kernel itself stays an ordinary cached ``@njit`` function; the
  entry is a few instructions compiled in milliseconds at start.

The ctypes side (libjack, the ring clock, memory locking) is ``_native``, which
imports no numba: a start that runs the engine library never loads this module.
"""

from __future__ import annotations

from . import _jit_cache  # noqa: F401  (first: a stale cached callback is dropped before it loads)
from llvmlite import ir
from numba import types
from numba.core.compiler_lock import global_compiler_lock
from numba.extending import intrinsic


# --- intrinsics for the audio thread -------------------------------------------------------
_I8P = ir.IntType(8).as_pointer()
_I32 = ir.IntType(32)
_I64 = ir.IntType(64)


def _fnptr(builder, addr, fnty):
    return builder.inttoptr(addr, fnty.as_pointer())


@intrinsic
def voidptr(typingctx, addr):
    """int64 address -> void* (for numba.carray)."""
    if not isinstance(addr, types.Integer):
        return None

    def codegen(context, builder, sig, args):
        return builder.inttoptr(args[0], _I8P)

    return types.voidptr(addr), codegen


@intrinsic
def call_ptr_ptr_u32(typingctx, fn, a, b):
    """``void* fn(void* a, uint32 b)`` (jack_port_get_buffer) -> the result as int64."""
    def codegen(context, builder, sig, args):
        fnty = ir.FunctionType(_I8P, [_I8P, _I32])
        pa = builder.inttoptr(args[1], _I8P)
        pb = builder.trunc(args[2], _I32) if args[2].type.width > 32 else args[2]
        res = builder.call(_fnptr(builder, args[0], fnty), [pa, pb])
        return builder.ptrtoint(res, _I64)

    return types.int64(types.int64, types.int64, b), codegen


@intrinsic
def call_u32_ptr(typingctx, fn, a):
    """``uint32 fn(void* a)`` (jack_midi_get_event_count, jack_last_frame_time) -> int64."""
    def codegen(context, builder, sig, args):
        fnty = ir.FunctionType(_I32, [_I8P])
        res = builder.call(_fnptr(builder, args[0], fnty), [builder.inttoptr(args[1], _I8P)])
        return builder.zext(res, _I64)

    return types.int64(types.int64, types.int64), codegen


@intrinsic
def call_i32_ptr_ptr_u32(typingctx, fn, a, b, c):
    """``int fn(void* a, void* b, uint32 c)`` (jack_midi_event_get) -> int64."""
    def codegen(context, builder, sig, args):
        fnty = ir.FunctionType(_I32, [_I8P, _I8P, _I32])
        pc = builder.trunc(args[3], _I32) if args[3].type.width > 32 else args[3]
        res = builder.call(_fnptr(builder, args[0], fnty),
                           [builder.inttoptr(args[1], _I8P), builder.inttoptr(args[2], _I8P),
                            pc])
        return builder.sext(res, _I64)

    return types.int64(types.int64, types.int64, types.int64, c), codegen


@intrinsic
def call_u64(typingctx, fn):
    """``uint64 fn(void)`` (jack_get_time, microseconds) -> int64."""
    def codegen(context, builder, sig, args):
        fnty = ir.FunctionType(_I64, [])
        return builder.call(_fnptr(builder, args[0], fnty), [])

    return types.int64(types.int64), codegen


@intrinsic
def call_i32_i32_ptr(typingctx, fn, a, b):
    """``int fn(int a, void* b)`` (clock_gettime) -> int64."""
    def codegen(context, builder, sig, args):
        fnty = ir.FunctionType(_I32, [_I32, _I8P])
        pa = builder.trunc(args[1], _I32) if args[1].type.width > 32 else args[1]
        res = builder.call(_fnptr(builder, args[0], fnty), [pa, builder.inttoptr(args[2], _I8P)])
        return builder.sext(res, _I64)

    return types.int64(types.int64, a, types.int64), codegen


@intrinsic
def address_of(typingctx, ptr):
    """``void*`` -> its address as int64 (the reverse of :func:`voidptr`)."""
    if not isinstance(ptr, types.RawPointer):
        return None

    def codegen(context, builder, sig, args):
        return builder.ptrtoint(args[0], _I64)

    return types.int64(ptr), codegen


@intrinsic
def fence_acquire(typingctx):
    """Reads after this see what the other thread wrote before its release fence."""
    def codegen(context, builder, sig, args):
        builder.fence("acquire")
        return context.get_dummy_value()

    return types.none(), codegen


@intrinsic
def fence_release(typingctx):
    """Writes before this are visible before any write after it."""
    def codegen(context, builder, sig, args):
        builder.fence("release")
        return context.get_dummy_value()

    return types.none(), codegen


# --- C entry points -------------------------------------------------------------------------
class CEntryPoint:
    """A C-ABI function in front of one compiled overload of an ``@njit`` function.

    ``address`` is what a C library takes as a callback; ``llvm_ir`` is the entry's
    own IR and ``kernel_llvm_ir`` the kernel's (with everything it calls). Keep
    the object alive as long as C may call the address. [main-thread]
    """

    def __init__(self, dispatcher, argtypes: tuple, name: str, *, void_return: bool = False):
        from numba.core.registry import cpu_target

        ctx = cpu_target.target_context
        argtypes = tuple(argtypes)
        if argtypes not in dispatcher.overloads:
            dispatcher.compile(argtypes)
        cres = dispatcher.overloads[argtypes]
        fndesc = cres.fndesc
        self.dispatcher = dispatcher
        self.argtypes = argtypes
        self.callee_address = cres.library.get_pointer_to_function(fndesc.llvm_func_name)
        if not self.callee_address:
            raise RuntimeError(f"no native code for {fndesc.llvm_func_name}")
        codegen = ctx.codegen()
        module = ctx.create_module(name)
        address = ir.Constant(_I64, self.callee_address)
        define_c_entry(ctx, module, fndesc, name,
                       lambda builder, fnty: builder.inttoptr(address, fnty.as_pointer()),
                       void_return=void_return)
        self.llvm_ir = str(module)
        with global_compiler_lock:       # numba's code libraries require it
            self._library = codegen.create_library(name)
            self._library.add_ir_module(module)
            self._library.finalize()
            self.address = self._library.get_pointer_to_function(name)
        self.name = name

    @property
    def kernel_llvm_ir(self) -> str:
        return self.dispatcher.inspect_llvm(self.argtypes)


def define_c_entry(ctx, module, fndesc, name: str, callee, *, void_return: bool = False):
    """Define ``name`` in ``module``: a C function taking ``fndesc``'s argument types that
    calls the kernel (``callee(builder, fnty)`` gives its function value, numba's calling
    convention) and returns its result (nothing with ``void_return``)."""
    ll_ret = ir.VoidType() if void_return else ctx.get_value_type(fndesc.restype)
    ll_args = [ctx.get_value_type(t) for t in fndesc.argtypes]
    fn = ir.Function(module, ir.FunctionType(ll_ret, ll_args), name)
    builder = ir.IRBuilder(fn.append_basic_block("entry"))
    fnty = ctx.call_conv.get_function_type(fndesc.restype, fndesc.argtypes)
    # numba's own calling convention builds the call (return slot, exception slot,
    # arguments); the status is ignored: the kernels cannot raise (error_model="numpy",
    # no bounds checks), and if one ever did, the zero-initialised return value (0: keep
    # running) goes back to C.
    _status, out = ctx.call_conv.call_function(builder, callee(builder, fnty), fndesc.restype,
                                               fndesc.argtypes, list(fn.args))
    if void_return:
        builder.ret_void()
    else:
        builder.ret(out)
    return fn


def python_api_calls(llvm_ir: str) -> list[str]:
    """Names of CPython / GIL / NRT-allocation functions *called* in ``llvm_ir``."""
    import re

    bad = ("numba_gil_ensure", "numba_gil_release", "PyGILState_", "PyErr_", "Py_",
           "NRT_MemInfo_alloc", "NRT_Allocate", "NRT_MemInfo_new", "numba_unpickle")
    found = set()
    for m in re.finditer(r"call [^@\n]*@\"?([A-Za-z_][\w.$]*)", llvm_ir):
        name = m.group(1)
        if name.startswith(bad):
            found.add(name)
    return sorted(found)
