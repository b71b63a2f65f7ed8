"""One root exception for everything Undertone rejects.

Messages name the thing that is wrong, show the value, and state what is
allowed (with its unit), so that the CLI can print them as one line.
"""


class UndertoneError(Exception):
    """Root of every error Undertone raises on purpose."""


class ParameterError(UndertoneError, ValueError):
    """A control or option value is out of range or of the wrong type."""


class PresetError(UndertoneError, ValueError):
    """A preset file is missing, malformed, or has an invalid field."""


class GestureError(UndertoneError, ValueError):
    """A gesture file is malformed or has an invalid breakpoint."""


class AudioFileError(UndertoneError, OSError):
    """An audio, probe or MIDI file cannot be read or written."""


class MidiFileError(UndertoneError, ValueError):
    """A MIDI file is corrupt, truncated or unsupported."""


class DeviceError(UndertoneError, OSError):
    """An audio or MIDI device is missing or cannot be opened."""


class OptionalDependencyError(UndertoneError, ImportError):
    """A feature needs a package that is not installed (the message says which)."""
