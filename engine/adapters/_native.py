"""ctypes and numba plumbing for a JACK client whose callbacks never touch Python.

Three pieces, each small, each here so that ``jack_rt`` can read like a design:

* ``load_libjack()`` and :class:`LibJack` -- the main-thread JACK API through
  ctypes (open/close, ports, callbacks, connections). Only the main thread calls
  these.
* numba intrinsics for the audio thread: call a C function given its raw address
  (``call_ptr_ptr_u32``, ``call_u32_ptr``, ``call_i32_ptr_ptr_u32``, ``call_u64``),
  turn an integer into a ``void*`` (``voidptr``), and memory fences. Raw
  addresses live in an int64 state array rather than as ctypes function objects
  in the kernel's globals, because numba's ``cache=True`` refuses functions that
  reference ctypes objects ("dynamic globals"); an address passed as data keeps
  the kernel cacheable (shared/REALTIME.md).
* :func:`c_entry_point` -- a C-ABI entry (``int f(uint32_t, void*)`` and the like)
  in front of an ``@njit`` function. ``numba.cfunc`` would give one too, but its
  wrapper always carries an error branch that calls ``numba_gil_ensure`` and
  ``PyErr_WriteUnraisable`` (numba/core/cpu.py, ``create_cfunc_wrapper``): dead
  code for a kernel that cannot raise, yet code that takes the GIL if it ever
  ran. Our entry is the same call with the same calling convention (built by
  numba's own ``call_conv``) minus that branch, so the compiled callback contains
  no call into the Python C API at all -- tests/test_realtime_jack.py checks the
  IR for it. The kernel itself stays an ordinary cached ``@njit`` function; the
  entry is a few instructions compiled in milliseconds at start.

Threading: everything here is [main-thread] except the intrinsics, which are
meant for [audio-thread] kernels.
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import ctypes.util

from . import _jit_cache  # noqa: F401  (first: a stale cached callback is dropped before it loads)
from llvmlite import ir
from numba import types
from numba.core.compiler_lock import global_compiler_lock
from numba.extending import intrinsic

from ..errors import DeviceError

LIBJACK_NAMES = ("libjack.so.0", "libjack.so")
NO_LIBJACK_MESSAGE = "libjack.so.0 not found"
NO_SERVER_MESSAGE = "no JACK server running; start one with: jackd -d dummy -r 48000 -p 128"

# --- JACK constants (jack/types.h) --------------------------------------------------------
JACK_NULL_OPTION = 0x00
JACK_NO_START_SERVER = 0x01          # JackNoStartServer: never spawn a server ourselves
JACK_SERVER_FAILED = 0x10            # jack_status_t bits
JACK_SERVER_ERROR = 0x20
JACK_NAME_NOT_UNIQUE = 0x04
JACK_PORT_IS_INPUT = 0x1
JACK_PORT_IS_OUTPUT = 0x2
JACK_PORT_IS_PHYSICAL = 0x4
JACK_PORT_IS_TERMINAL = 0x10
JACK_CAPTURE_LATENCY = 0            # jack_latency_callback_mode_t
JACK_PLAYBACK_LATENCY = 1
JACK_DEFAULT_AUDIO_TYPE = b"32 bit float mono audio"
JACK_DEFAULT_MIDI_TYPE = b"8 bit raw midi"

# jack_midi_event_t (jack/midiport.h) on LP64: uint32 time; size_t size; uint8 *buffer
MIDI_EVENT_WORDS = 3                 # three 8-byte words (time is padded to 8)
MIDI_EVENT_TIME = 0
MIDI_EVENT_SIZE = 1
MIDI_EVENT_BUFFER = 2

# The process callback's C type (jack/types.h), to call a C entry from Python offline.
PROCESS_CALLBACK = ctypes.CFUNCTYPE(ctypes.c_int, ctypes.c_uint32, ctypes.c_void_p)


class LibJack:
    """The part of libjack the main thread uses, with argument and result types set.

    [main-thread]. Function *addresses* for the audio thread come from
    :meth:`address`.
    """

    def __init__(self, lib: ctypes.CDLL):
        self.lib = lib
        c_void_p, c_char_p, c_int, c_uint32 = (ctypes.c_void_p, ctypes.c_char_p, ctypes.c_int,
                                               ctypes.c_uint32)
        self._proto("jack_client_open", c_void_p, [c_char_p, c_int, ctypes.POINTER(c_int)])
        self._proto("jack_client_close", c_int, [c_void_p])
        self._proto("jack_get_client_name", c_char_p, [c_void_p])
        self._proto("jack_get_buffer_size", c_uint32, [c_void_p])
        self._proto("jack_get_sample_rate", c_uint32, [c_void_p])
        self._proto("jack_port_register", c_void_p,
                    [c_void_p, c_char_p, c_char_p, ctypes.c_ulong, ctypes.c_ulong])
        self._proto("jack_port_name", c_char_p, [c_void_p])
        self._proto("jack_port_by_name", c_void_p, [c_void_p, c_char_p])
        self._proto("jack_port_flags", c_int, [c_void_p])
        self._proto("jack_port_type", c_char_p, [c_void_p])
        self._proto("jack_set_process_callback", c_int, [c_void_p, c_void_p, c_void_p])
        self._proto("jack_set_xrun_callback", c_int, [c_void_p, c_void_p, c_void_p])
        self._proto("jack_on_shutdown", None, [c_void_p, c_void_p, c_void_p])
        self._proto("jack_activate", c_int, [c_void_p])
        self._proto("jack_deactivate", c_int, [c_void_p])
        self._proto("jack_connect", c_int, [c_void_p, c_char_p, c_char_p])
        self._proto("jack_get_ports", ctypes.POINTER(c_char_p),
                    [c_void_p, c_char_p, c_char_p, ctypes.c_ulong])
        self._proto("jack_free", None, [c_void_p])
        self._proto("jack_frame_time", c_uint32, [c_void_p])
        self._proto("jack_port_get_buffer", c_void_p, [c_void_p, c_uint32])
        self._proto("jack_midi_get_event_count", c_uint32, [c_void_p])
        self._proto("jack_midi_event_get", c_int, [c_void_p, c_void_p, c_uint32])
        self._proto("jack_get_time", ctypes.c_uint64, [])
        self._proto("jack_last_frame_time", c_uint32, [c_void_p])
        self._proto("jack_set_error_function", None, [c_void_p])
        self._proto("jack_set_info_function", None, [c_void_p])
        self._proto("jack_port_get_latency_range", None,
                    [c_void_p, c_int, ctypes.POINTER(c_uint32 * 2)])

    def _proto(self, name, restype, argtypes) -> None:
        fn = getattr(self.lib, name)
        fn.restype = restype
        fn.argtypes = argtypes
        setattr(self, name, fn)

    def address(self, name: str) -> int:
        """Raw address of a libjack function, for a kernel to call through an intrinsic."""
        return ctypes.cast(getattr(self.lib, name), ctypes.c_void_p).value

    def get_ports(self, client, name_pattern: bytes | None, type_pattern: bytes | None,
                  flags: int) -> list[str]:
        arr = self.jack_get_ports(client, name_pattern, type_pattern, flags)
        if not arr:
            return []
        names = []
        i = 0
        while arr[i]:
            names.append(arr[i].decode())
            i += 1
        self.jack_free(ctypes.cast(arr, ctypes.c_void_p))
        return names


@contextlib.contextmanager
def quiet_stderr():
    """Silence C-level stderr (libjack prints its connection attempts) for a moment.

    [main-thread] only: it swaps file descriptor 2, so keep it around calls
    like jack_client_open, never around anything that runs while audio plays.
    """
    try:
        sys.stderr.flush()
    except Exception:
        pass
    saved = os.dup(2)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 2)
        yield
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)


CLOCK_GETTIME = 0        # ring_clock kinds: clock_gettime(id, &timespec) (POSIX)
QPC = 1                  # QueryPerformanceCounter(&count), at a frequency (Windows)


def ring_clock() -> tuple[int, int, int, object]:
    """The clock the MIDI ring's two sides share: (kind, the C function's address, its
    clock id or QPC frequency, the Python function reading it in ns).

    The MIDI thread stamps arrivals with the Python function; the audio callback
    reads the same clock through the address. Linux: clock_gettime(CLOCK_MONOTONIC)
    and time.monotonic_ns. macOS: time.monotonic is mach_absolute_time, which does
    not count sleep while CLOCK_MONOTONIC does, so CLOCK_UPTIME_RAW (the same clock
    as mach_absolute_time, in ns). Windows: QueryPerformanceCounter and
    time.perf_counter_ns (Python's QPC clock). (0, 0, 0, time.monotonic_ns) where
    none is found: the ring then places every message at frame 0."""
    import time

    info = time.get_clock_info("monotonic").implementation
    try:
        if sys.platform == "win32":
            if "QueryPerformanceCounter" not in time.get_clock_info("perf_counter").implementation:
                raise OSError("perf_counter is not QueryPerformanceCounter")
            k32 = ctypes.WinDLL("kernel32")
            freq = ctypes.c_int64(0)
            if not k32.QueryPerformanceFrequency(ctypes.byref(freq)) or freq.value <= 0:
                raise OSError("no performance counter")
            fn = ctypes.cast(k32.QueryPerformanceCounter, ctypes.c_void_p).value
            return QPC, fn or 0, int(freq.value), time.perf_counter_ns
        clock_id = time.CLOCK_MONOTONIC
        if "mach_absolute_time" in info:
            clock_id = time.CLOCK_UPTIME_RAW
        elif "CLOCK_MONOTONIC" not in info:
            raise OSError(f"time.monotonic is {info}")
        fn = ctypes.cast(ctypes.CDLL(None).clock_gettime, ctypes.c_void_p).value
        return CLOCK_GETTIME, fn or 0, int(clock_id), time.monotonic_ns
    except (OSError, AttributeError):
        return CLOCK_GETTIME, 0, 0, time.monotonic_ns


MCL_CURRENT = 1
MCL_FUTURE = 2


def lock_memory() -> bool:
    """mlockall(MCL_CURRENT | MCL_FUTURE); False (and nothing else) when not permitted."""
    try:
        libc = ctypes.CDLL(None, use_errno=True)
        return libc.mlockall(MCL_CURRENT | MCL_FUTURE) == 0
    except (OSError, AttributeError):
        return False


def open_client(jack, name: bytes, options: int, status) -> int:
    """jack_client_open without libjack's chatter on stderr when no server runs."""
    with quiet_stderr():
        return jack.jack_client_open(name, options, status)


def open_error(name: str, status: int) -> DeviceError:
    """The one-line error for a jack_client_open that returned NULL with ``status``."""
    if status & (JACK_SERVER_FAILED | JACK_SERVER_ERROR):
        return DeviceError(NO_SERVER_MESSAGE)
    return DeviceError(f"cannot open JACK client {name!r} (jack_status 0x{status:x})")


def load_libjack() -> LibJack:
    """[main-thread] The JACK client library, or DeviceError saying what to install."""
    names = list(LIBJACK_NAMES)
    found = ctypes.util.find_library("jack")
    if found and found not in names:
        names.append(found)
    for name in names:
        try:
            return LibJack(ctypes.CDLL(name))
        except OSError:
            continue
    raise DeviceError(f"{NO_LIBJACK_MESSAGE}; install the JACK client library "
                      "(Debian: apt-get install jackd2)")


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
        ll_ret = ir.VoidType() if void_return else ctx.get_value_type(fndesc.restype)
        ll_args = [ctx.get_value_type(t) for t in fndesc.argtypes]
        fn = ir.Function(module, ir.FunctionType(ll_ret, ll_args), name)
        builder = ir.IRBuilder(fn.append_basic_block("entry"))
        callee_ty = ctx.call_conv.get_function_type(fndesc.restype, fndesc.argtypes)
        callee = builder.inttoptr(ir.Constant(_I64, self.callee_address), callee_ty.as_pointer())
        # numba's own calling convention builds the call (return slot, exception slot,
        # arguments); the status is ignored: the kernel cannot raise, and if it ever
        # did, the zero-initialised return value (0: keep running) goes back to C.
        _status, out = ctx.call_conv.call_function(builder, callee, fndesc.restype,
                                                   fndesc.argtypes, list(fn.args))
        if void_return:
            builder.ret_void()
        else:
            builder.ret(out)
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


__all__ = ["LibJack", "load_libjack", "CEntryPoint", "python_api_calls", "voidptr",
           "call_ptr_ptr_u32", "call_u32_ptr", "call_i32_ptr_ptr_u32", "call_u64",
           "call_i32_i32_ptr", "address_of",
           "fence_acquire", "fence_release"]
