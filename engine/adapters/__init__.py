"""Adapters at the edges: audio files, JACK and PortAudio, MIDI ports, caches, the
plugin and engine-library builds. Importing the package loads nothing heavy: the
numba callbacks' cache guard runs with them (``_jit_cache``)."""
