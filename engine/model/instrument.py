"""An instrument: the strings it has (or its poly voices) and how notes reach them.

``mode = "strings"``: one voice per declared string (a violin has four); notes
go to the string a player would use (see kernels/engine_block.allocate_string).
``mode = "poly"``: ``voices`` independent copies of the first string, for sound
design, with voice stealing (oldest released first).

``bowing = "player"``: the bow controls put every note at the same place of its
own Schelleng diagram (the position is a fraction of the stopped length, the
force scales with the string's impedance; see README "The player's bowing").
``bowing = "fixed"``: the raw SI controls (the bow stays put while the finger
stops the string), for research presets.
"""

from __future__ import annotations

from dataclasses import dataclass, field

MODES = ("strings", "poly")
BOWINGS = ("player", "fixed")
RELEASES = ("lift", "stop")
OUTPUTS = ("body", "bridge")
# The modal data's arithmetic: float32 has twice the strings per vector register
# (difference-form recursion, engine.kernels.lanes_simd); the bow, body and output
# stay float64 either way.
PRECISIONS = ("float64", "float32")
MAX_VOICES = 512


@dataclass(frozen=True)
class Instrument:
    name: str
    description: str
    strings: tuple                    # of presets.Preset, lowest first
    mode: str = "strings"
    bowing: str = "player"            # controls at a place of each note's diagram, or raw SI
    voices: int = 1
    release: str = "lift"             # note off: lift the bow, or stop it on the string
    output: str = "body"
    mpe: bool = False
    pitch_bend_range_semitones: float = 2.0
    params: dict = field(default_factory=dict)     # parameter key -> default value
    midi_map: tuple = ()                           # engine.midi.MidiMapping entries
    string_names: tuple = ()
    source: str = ""
    demo: str = ""                                  # a gesture or MIDI file that shows it off
    expect: dict = field(default_factory=dict)      # what the demo should measure
    precision: str = "float64"                      # of the modal lanes (PRECISIONS)

    @property
    def voice_count(self) -> int:
        return self.voices if self.mode == "poly" else len(self.strings)

    def voice_strings(self) -> tuple:
        """The string preset behind each voice."""
        if self.mode == "poly":
            return (self.strings[0],) * self.voices
        return tuple(self.strings)
