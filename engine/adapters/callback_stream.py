"""What a stream driven by the compiled callback does the same way on every driver.

``jack_rt.JackStream`` (a JACK client) and ``portaudio_rt.PortAudioStream`` (a
PortAudio stream) run one compiled callback over one ``jack_rt.CallbackState``.
Posting events, the fade-out on stop, the context-manager protocol, the block
times and the counters in ``stats()`` are the same for both, so they live here;
each driver says how long its period is, whether the callback still runs, and
how it lets go of its device.

[main-thread] throughout: the audio thread only ever sees the state's arrays.
"""

from __future__ import annotations

import time

import numpy as np

from ..runtime import events as E
from . import callback_layout as J

STOP_TIMEOUT_S = 1.0     # the fade (all notes off in the callback) is waited for this long
STOP_PERIODS = 3         # periods to let the faded period reach the outputs


class CallbackStream:
    """The base of the two streams. A subclass sets ``engine``, ``state``,
    ``sample_rate``, ``_started`` and ``_closed``, and gives ``_period_frames()``,
    ``_can_fade()`` (the callback still runs), ``_after_fade()`` and ``_release()``
    (let go of the device; called once, also when start failed)."""

    def post_events(self, rows) -> int:
        """Send engine event rows (an EventBuffer or (n, 7) array) to the callback; they
        apply at the start of the next period (their offsets are ignored), before
        that period's MIDI. Rows posted before start() wait for the first period.
        Returns how many were queued (lock-free, never blocks)."""
        if isinstance(rows, E.EventBuffer):
            rows = rows.rows()
        return self.state.post_rows(rows)

    def stop(self) -> None:
        """Fade out (all notes off in the callback), stop, let go of the device.

        Within STOP_TIMEOUT_S plus a few periods; safe to call twice, and after the
        device or server has gone. The engine is reset afterwards (its parameters
        are kept)."""
        if self._closed:
            return
        try:
            if self._started and self._can_fade():
                ctr = self.state.ctr
                ctr[J.C_STOP_REQ] = 1
                period_s = self._period_frames() / self.sample_rate
                deadline = time.monotonic() + STOP_TIMEOUT_S
                while ctr[J.C_STOP_STAGE] < 2 and time.monotonic() < deadline:
                    time.sleep(period_s / 2)
                time.sleep(STOP_PERIODS * period_s)
                self._after_fade()
        finally:
            self._started = False
            self._closed = True
            self._release()
            if self.engine.active:
                self.engine.reset()

    def close(self) -> None:
        self.stop()

    def __enter__(self):
        self.start()
        return self

    def __exit__(self, *exc):
        self.stop()

    def __del__(self):
        try:
            self.stop()
        except Exception:
            pass

    def _after_fade(self) -> None:
        """The faded period is out: what the driver does before letting go."""

    # --- measurements ---------------------------------------------------------------------
    def block_times_us(self, first: int = 0, last: int | None = None) -> np.ndarray:
        """Durations (microseconds) of callbacks number first..last-1 (default: all so
        far); only the latest BLOCK_RING are kept."""
        done = int(self.state.ctr[J.C_CALLBACKS])
        last = done if last is None else min(int(last), done)
        first = max(int(first), last - J.BLOCK_RING, 0)
        idx = np.arange(first, last) % J.BLOCK_RING
        return self.state.ring[idx].astype(np.float64)

    def _counter_stats(self) -> tuple[np.ndarray, dict]:
        """(a copy of the counters, the --stats fields every driver reports)."""
        ctr = self.state.ctr.copy()
        us = self.block_times_us(0, int(ctr[J.C_CALLBACKS]))
        p50, p99 = (np.percentile(us, [50, 99]) if us.size else (float("nan"), float("nan")))
        return ctr, {
            "callbacks": int(ctr[J.C_CALLBACKS]),
            "xruns": int(ctr[J.C_XRUNS]),
            "missed_periods": int(ctr[J.C_MISSED]),
            "midi_events": int(ctr[J.C_MIDI_EVENTS] + ctr[J.C_MR_MESSAGES]),
            "midi_ring_messages": int(ctr[J.C_MR_MESSAGES]),
            "midi_ring_dropped": int(ctr[J.C_MR_DROPPED] + ctr[J.C_MR_FULL]),
            "midi_ring_deferred_periods": int(ctr[J.C_MR_DEFERRED]),
            "dropped_events": int(ctr[J.C_DROPPED]),
            "chunked_periods": int(ctr[J.C_CHUNKED]),
            "block_us_p50": float(p50),
            "block_us_p99": float(p99),
            "block_us_max": float(ctr[J.C_BLOCK_MAX_US]),
            # what ran: the callback's and the engine block's back ends ("aot": the
            # engine library; "numba")
            "callback_backend": self.state.calls.backend,
            "engine_backend": getattr(getattr(self.engine, "kernels", None), "name", None),
        }
