"""Adapters at the edges: files, (later) audio devices and MIDI ports."""
