"""What the compiled test clients (recorder.py, sender.py) share.

Their JACK process callbacks are numba ``cfunc``s that never take the GIL: a
Python callback (python-jack) waits for the interpreter every cycle and was the
late client in most of the notes the latency benchmark and the live tests could
not measure on this VM. The libjack plumbing is undertone's own
(engine/adapters/_native.py); the two MIDI calls the sender needs, and that the
engine never makes, are here.
"""

from __future__ import annotations

import ctypes

from llvmlite import ir
from numba import types
from numba.extending import intrinsic

from undertone.engine.adapters import _native as N
from undertone.engine.adapters import _native_jit as NJ

_I8P, _I32, _I64, _fn = NJ._I8P, NJ._I32, NJ._I64, NJ._fnptr


@intrinsic
def call_void_ptr(typingctx, fn, a):
    """``void fn(void* a)`` (jack_midi_clear_buffer)."""
    def codegen(context, builder, sig, args):
        fnty = ir.FunctionType(ir.VoidType(), [_I8P])
        builder.call(_fn(builder, args[0], fnty), [builder.inttoptr(args[1], _I8P)])
        return context.get_dummy_value()

    return types.none(types.int64, types.int64), codegen


@intrinsic
def call_midi_write(typingctx, fn, buf, time, data, size):
    """``int fn(void* buf, uint32 time, const uint8* data, size_t size)``
    (jack_midi_event_write) -> int64."""
    def codegen(context, builder, sig, args):
        fnty = ir.FunctionType(_I32, [_I8P, _I32, _I8P, _I64])
        res = builder.call(_fn(builder, args[0], fnty),
                           [builder.inttoptr(args[1], _I8P), builder.trunc(args[2], _I32),
                            builder.inttoptr(args[3], _I8P), args[4]])
        return builder.sext(res, _I64)

    return types.int64(types.int64, types.int64, types.int64, types.int64, types.int64), codegen


class Client:
    """[main-thread] One JACK client opened through libjack, with its rate and period."""

    def __init__(self, name: str):
        self.jack = N.load_libjack()
        status = ctypes.c_int(0)
        self.client = N.open_client(self.jack, name.encode(), N.JACK_NO_START_SERVER,
                                    ctypes.byref(status))
        if not self.client:
            raise SystemExit(str(N.open_error(name, status.value)))
        self.name = self.jack.jack_get_client_name(self.client).decode()
        self.period = int(self.jack.jack_get_buffer_size(self.client))
        self.rate = int(self.jack.jack_get_sample_rate(self.client))

    def port(self, name: str, *, midi=False, output=False) -> int:
        kind = N.JACK_DEFAULT_MIDI_TYPE if midi else N.JACK_DEFAULT_AUDIO_TYPE
        flags = N.JACK_PORT_IS_OUTPUT if output else N.JACK_PORT_IS_INPUT
        port = self.jack.jack_port_register(self.client, name.encode(), kind, flags, 0)
        if not port:
            raise SystemExit(f"cannot register port {name}")
        return port

    def activate(self, process, state) -> None:
        """Run the cfunc ``process`` with ``state`` (a numpy array) as its argument."""
        self.jack.jack_set_process_callback(self.client, process.address, state.ctypes.data)
        if self.jack.jack_activate(self.client) != 0:
            raise SystemExit("jack_activate failed")

    def connect(self, source: str, destination: str) -> None:
        if self.jack.jack_connect(self.client, source.encode(), destination.encode()) != 0:
            raise SystemExit(f"cannot connect {source} to {destination}")

    def close(self) -> None:
        self.jack.jack_deactivate(self.client)
        self.jack.jack_client_close(self.client)
