"""ctypes plumbing for a JACK client whose callbacks never touch Python (no numba).

* ``load_libjack()`` and :class:`LibJack` -- the main-thread JACK API through
  ctypes (open/close, ports, callbacks, connections). Only the main thread calls
  these.
* ``ring_clock()`` (the clock the callbacks and the MIDI ring share),
  ``lock_memory()``, ``quiet_stderr()`` and the JACK constants the callbacks read.

The callbacks' numba side (address-calling intrinsics, fences, C entry points) is
``_native_jit``; this module imports no numba, so a start that runs the engine
library's compiled callbacks never loads numba. Threading: [main-thread].
"""

from __future__ import annotations

import contextlib
import ctypes
import os
import sys
import ctypes.util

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
