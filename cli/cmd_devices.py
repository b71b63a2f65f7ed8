"""``undertone devices``: audio outputs and MIDI inputs this machine offers."""

from __future__ import annotations


def register(sub) -> None:
    p = sub.add_parser("devices", help="list audio devices, JACK ports and MIDI inputs")
    p.set_defaults(func=run)


def run(args) -> int:
    print("JACK:")
    for line in _jack():
        print(f"  {line}")
    print("PortAudio outputs:")
    for line in _portaudio():
        print(f"  {line}")
    print("MIDI inputs (rtmidi):")
    for line in _midi():
        print(f"  {line}")
    return 0


def _jack() -> list[str]:
    try:
        from ..engine.adapters import _native as N

        jack = N.load_libjack()
    except Exception as exc:
        return [f"(libjack not available: {exc})"]
    import ctypes

    status = ctypes.c_int(0)
    client = N.open_client(jack, b"undertone-devices", N.JACK_NO_START_SERVER,
                                   ctypes.byref(status))
    if not client:
        return ["(no JACK server running; start one with: jackd -d dummy -r 48000 -p 128)"]
    try:
        rate = jack.jack_get_sample_rate(client)
        size = jack.jack_get_buffer_size(client)
        lines = [f"server at {rate} Hz, {size} frames per period"]
        for kind, port_type in (("audio", N.JACK_DEFAULT_AUDIO_TYPE),
                                ("midi", N.JACK_DEFAULT_MIDI_TYPE)):
            for name in jack.get_ports(client, None, port_type, 0):
                lines.append(f"{kind:5} {name}")
        return lines
    finally:
        jack.jack_client_close(client)


def _portaudio() -> list[str]:
    """Host APIs and outputs with PortAudio's indices (what --host-api and
    --audio-device take)."""
    from ..engine.adapters import _portaudio as PA
    from ..engine.errors import DeviceError

    try:
        pa = PA.load("undertone-devices")
    except DeviceError as exc:
        return [f"(PortAudio not available: {exc})"]
    apis = PA.host_apis(pa)
    lines = ["host APIs: " + ", ".join(f"{h.index} {h.name}" for h in apis)]
    lines += [d.label() for d in PA.output_devices(pa)] or ["(no output devices)"]
    return lines


def _midi() -> list[str]:
    from ..engine.adapters.preflight import rtmidi_backend
    from ..engine.errors import DeviceError

    try:
        found = rtmidi_backend("MIDI input")    # says how to install python-rtmidi if missing
    except DeviceError as exc:
        return [f"(rtmidi not available: {exc})"]
    return [f"{n} ({found.api})" for n in found.inputs] or [f"(none, {found.api} API)"]
