"""PortAudio's C API through ctypes, for the main thread (no numba here).

The library is the one sounddevice would load: the system's ``libportaudio.so.2``
(Debian: libportaudio2, which has the JACK host API), else the copy that the
``_sounddevice_data`` package ships (macOS, Windows). sounddevice itself is not
imported: it calls ``Pa_Initialize`` at import, and the JACK host API's client
name can be set only before that (``PaJack_SetClientName``).

* :func:`load` -- the library with argument and result types set, initialised
  once per process (with C-level stderr silenced: ALSA and libjack print their
  probing).
* :func:`host_apis`, :func:`output_devices` -- what ``undertone devices`` lists,
  with PortAudio's own indices.
* :func:`find_output` -- ``--audio-device`` and ``--host-api`` (a name or an
  index as listed) to one device; :func:`check_output` -- ``Pa_IsFormatSupported``.

[main-thread] for everything. The audio thread never comes here: the stream
callback (engine/adapters/rt_kernels.py, handed over by portaudio_rt.py) is compiled
code that PortAudio calls.
"""

from __future__ import annotations

import ctypes
import ctypes.util
import dataclasses
import importlib.util
import os
import sys

from ..errors import DeviceError
from . import _native as N

LIB_NAMES = ("libportaudio.so.2", "libportaudio.so", "libportaudio.2.dylib")
INSTALL = "install libportaudio2 (Debian) or pip install sounddevice"

PA_NO_ERROR = 0
PA_NO_DEVICE = -1
PA_FLOAT32 = 0x00000001
PA_CLIP_OFF = 0x00000001
PA_DITHER_OFF = 0x00000002
PA_FORMAT_IS_SUPPORTED = 0
PA_FRAMES_PER_BUFFER_UNSPECIFIED = 0

# PaStreamCallbackFlags (portaudio.h)
PA_INPUT_UNDERFLOW = 0x1
PA_INPUT_OVERFLOW = 0x2
PA_OUTPUT_UNDERFLOW = 0x4
PA_OUTPUT_OVERFLOW = 0x8
PA_PRIMING_OUTPUT = 0x10
# PaStreamCallbackResult
PA_CONTINUE = 0


class HostApiInfo(ctypes.Structure):
    _fields_ = [("structVersion", ctypes.c_int), ("type", ctypes.c_int),
                ("name", ctypes.c_char_p), ("deviceCount", ctypes.c_int),
                ("defaultInputDevice", ctypes.c_int), ("defaultOutputDevice", ctypes.c_int)]


class DeviceInfo(ctypes.Structure):
    _fields_ = [("structVersion", ctypes.c_int), ("name", ctypes.c_char_p),
                ("hostApi", ctypes.c_int), ("maxInputChannels", ctypes.c_int),
                ("maxOutputChannels", ctypes.c_int),
                ("defaultLowInputLatency", ctypes.c_double),
                ("defaultLowOutputLatency", ctypes.c_double),
                ("defaultHighInputLatency", ctypes.c_double),
                ("defaultHighOutputLatency", ctypes.c_double),
                ("defaultSampleRate", ctypes.c_double)]


class StreamParameters(ctypes.Structure):
    _fields_ = [("device", ctypes.c_int), ("channelCount", ctypes.c_int),
                ("sampleFormat", ctypes.c_ulong), ("suggestedLatency", ctypes.c_double),
                ("hostApiSpecificStreamInfo", ctypes.c_void_p)]


class StreamInfo(ctypes.Structure):
    _fields_ = [("structVersion", ctypes.c_int), ("inputLatency", ctypes.c_double),
                ("outputLatency", ctypes.c_double), ("sampleRate", ctypes.c_double)]


class LibPortAudio:
    """The PortAudio functions the main thread calls, typed. [main-thread]"""

    def __init__(self, lib: ctypes.CDLL, path: str):
        self.lib = lib
        self.path = path
        vp, i, d, ul = ctypes.c_void_p, ctypes.c_int, ctypes.c_double, ctypes.c_ulong
        self._proto("Pa_Initialize", i, [])
        self._proto("Pa_Terminate", i, [])
        self._proto("Pa_GetVersionText", ctypes.c_char_p, [])
        self._proto("Pa_GetErrorText", ctypes.c_char_p, [i])
        self._proto("Pa_GetHostApiCount", i, [])
        self._proto("Pa_GetHostApiInfo", ctypes.POINTER(HostApiInfo), [i])
        self._proto("Pa_GetDeviceCount", i, [])
        self._proto("Pa_GetDefaultOutputDevice", i, [])
        self._proto("Pa_GetDeviceInfo", ctypes.POINTER(DeviceInfo), [i])
        self._proto("Pa_IsFormatSupported", i,
                    [vp, ctypes.POINTER(StreamParameters), d])
        self._proto("Pa_OpenStream", i,
                    [ctypes.POINTER(vp), vp, ctypes.POINTER(StreamParameters), d, ul, ul,
                     vp, vp])
        self._proto("Pa_SetStreamFinishedCallback", i, [vp, vp])
        self._proto("Pa_StartStream", i, [vp])
        self._proto("Pa_StopStream", i, [vp])
        self._proto("Pa_AbortStream", i, [vp])
        self._proto("Pa_CloseStream", i, [vp])
        self._proto("Pa_IsStreamActive", i, [vp])
        self._proto("Pa_GetStreamInfo", ctypes.POINTER(StreamInfo), [vp])
        self.initialized = False

    def _proto(self, name, restype, argtypes) -> None:
        fn = getattr(self.lib, name)
        fn.restype = restype
        fn.argtypes = argtypes
        setattr(self, name, fn)

    def error_text(self, code: int) -> str:
        text = self.Pa_GetErrorText(code)
        return text.decode(errors="replace") if text else f"PortAudio error {code}"

    def initialize(self, jack_client_name: str | None = None) -> None:
        """Pa_Initialize once per process. ``jack_client_name``: the JACK host API's
        client name, if PortAudio was not initialised before in this process."""
        if self.initialized:
            return
        if jack_client_name:
            try:
                fn = self.lib.PaJack_SetClientName
                fn.restype, fn.argtypes = ctypes.c_int, [ctypes.c_char_p]
                self._client_name = jack_client_name.encode()   # PortAudio keeps the pointer
                fn(self._client_name)
            except AttributeError:          # built without the JACK host API
                pass
        with N.quiet_stderr():               # ALSA's and libjack's probing
            err = self.Pa_Initialize()
        if err != PA_NO_ERROR:
            raise DeviceError(f"PortAudio does not start: {self.error_text(err)}")
        self.initialized = True

    def jack_client_name(self) -> str | None:
        """The JACK host API's client name (PaJack_GetClientName), None without one."""
        try:
            fn = self.lib.PaJack_GetClientName
        except AttributeError:
            return None
        # PaError PaJack_GetClientName(const char **clientName)   (pa_jack.h)
        fn.restype, fn.argtypes = ctypes.c_int, [ctypes.POINTER(ctypes.c_char_p)]
        name = ctypes.c_char_p()
        if fn(ctypes.byref(name)) != PA_NO_ERROR or not name.value:
            return None
        return name.value.decode(errors="replace")


_LIB: list = []


def _candidates() -> list[str]:
    names = list(LIB_NAMES)
    found = ctypes.util.find_library("portaudio")
    if found and found not in names:
        names.append(found)
    spec = importlib.util.find_spec("_sounddevice_data")     # sounddevice's own copy
    if spec is not None and spec.submodule_search_locations:
        base = os.path.join(list(spec.submodule_search_locations)[0], "portaudio-binaries")
        if os.path.isdir(base):
            for f in sorted(os.listdir(base)):
                if f.startswith("libportaudio") and ("64" in f or sys.maxsize < 2 ** 32):
                    names.append(os.path.join(base, f))
    return names


def load(jack_client_name: str | None = "undertone") -> LibPortAudio:
    """[main-thread] libportaudio, initialised; DeviceError (one line) when missing."""
    if not _LIB:
        for name in _candidates():
            try:
                _LIB.append(LibPortAudio(ctypes.CDLL(name), name))
                break
            except (OSError, AttributeError):
                continue
        else:
            raise DeviceError(f"PortAudio (libportaudio.so.2) not found; {INSTALL}")
    lib = _LIB[0]
    lib.initialize(jack_client_name)
    return lib


@dataclasses.dataclass(frozen=True)
class HostApi:
    index: int
    name: str
    default_output: int          # a device index, -1 for none


@dataclasses.dataclass(frozen=True)
class Device:
    """One output device as PortAudio numbers it (the index ``undertone devices`` shows)."""

    index: int
    name: str
    host_api: int
    host_api_name: str
    max_output_channels: int
    default_sample_rate_hz: float
    default_low_output_latency_s: float

    def label(self) -> str:
        return (f"{self.index:3d} {self.name} ({self.host_api_name}, "
                f"{self.max_output_channels} ch, {self.default_sample_rate_hz:.0f} Hz)")


def host_apis(pa: LibPortAudio) -> list[HostApi]:
    out = []
    for i in range(max(pa.Pa_GetHostApiCount(), 0)):
        info = pa.Pa_GetHostApiInfo(i)
        if info:
            out.append(HostApi(i, info.contents.name.decode(errors="replace"),
                               int(info.contents.defaultOutputDevice)))
    return out


def output_devices(pa: LibPortAudio) -> list[Device]:
    apis = {h.index: h.name for h in host_apis(pa)}
    out = []
    for i in range(max(pa.Pa_GetDeviceCount(), 0)):
        info = pa.Pa_GetDeviceInfo(i)
        if not info or info.contents.maxOutputChannels <= 0:
            continue
        c = info.contents
        out.append(Device(i, c.name.decode(errors="replace"), int(c.hostApi),
                          apis.get(int(c.hostApi), "?"), int(c.maxOutputChannels),
                          float(c.defaultSampleRate), float(c.defaultLowOutputLatency)))
    return out


def _names(items) -> str:
    items = list(items)
    return ", ".join(items[:12]) + (f", ... ({len(items) - 12} more)" if len(items) > 12
                                    else "") if items else "(none)"


def find_host_api(pa: LibPortAudio, host_api: str | None) -> HostApi | None:
    """``--host-api``: an index or a name (exact, else a unique case-insensitive part)."""
    if host_api is None:
        return None
    apis = host_apis(pa)
    listing = _names(f"{h.index} {h.name}" for h in apis)
    text = host_api.strip()
    if text.isdigit():
        for h in apis:
            if h.index == int(text):
                return h
        raise DeviceError(f"no PortAudio host API number {text}; host APIs: {listing}")
    exact = [h for h in apis if h.name == text]
    part = [h for h in apis if text.lower() in h.name.lower()]
    found = exact or part
    if len(found) != 1:
        what = "no" if not found else "more than one"
        raise DeviceError(f"{what} PortAudio host API {host_api!r}; host APIs: {listing}")
    return found[0]


def find_output(pa: LibPortAudio, device: str | None, host_api: str | None = None) -> Device:
    """[main-thread] The output ``device`` (an index or a name as ``undertone devices``
    lists them; None: the host API's default output, else PortAudio's) among the
    outputs of ``host_api`` (index or name; None: any). DeviceError (one line,
    listing what exists) when there is none."""
    api = find_host_api(pa, host_api)
    outputs = [d for d in output_devices(pa) if api is None or d.host_api == api.index]
    listing = _names(f"{d.index} {d.name} ({d.host_api_name})" for d in outputs)
    if not outputs:
        wanted = "" if device is None else f" for --audio-device {device!r}"
        within = f" on host API {api.name!r}" if api else ""
        every = _names(f"{d.index} {d.name} ({d.host_api_name})" for d in output_devices(pa))
        raise DeviceError(f"no audio output device{within}{wanted}; PortAudio sees: {every}")
    if device is None:
        default = api.default_output if api is not None else pa.Pa_GetDefaultOutputDevice()
        for d in outputs:
            if d.index == default:
                return d
        return outputs[0]
    text = device.strip()
    if text.isdigit():
        for d in outputs:
            if d.index == int(text):
                return d
        raise DeviceError(f"no audio output number {text}; available: {listing}")
    exact = [d for d in outputs if d.name == text]
    part = [d for d in outputs if text.lower() in d.name.lower()]
    found = exact[:1] or part
    if len(found) != 1:
        what = "no" if not found else "more than one"
        raise DeviceError(f"{what} audio output {device!r}; available: {listing}")
    return found[0]


def output_parameters(dev: Device, channels: int) -> StreamParameters:
    return StreamParameters(dev.index, channels, PA_FLOAT32, dev.default_low_output_latency_s,
                            None)


def check_output(pa: LibPortAudio, dev: Device, channels: int, sample_rate_hz: float) -> None:
    """DeviceError when ``dev`` refuses ``channels`` float32 channels at the rate."""
    params = output_parameters(dev, channels)
    err = pa.Pa_IsFormatSupported(None, ctypes.byref(params), float(sample_rate_hz))
    if err != PA_FORMAT_IS_SUPPORTED:
        raise DeviceError(f"audio output {dev.index} {dev.name!r} ({dev.host_api_name}) "
                          f"refuses {channels} float32 channels at {sample_rate_hz:g} Hz "
                          f"({pa.error_text(err)}); its default rate is "
                          f"{dev.default_sample_rate_hz:g} Hz")
