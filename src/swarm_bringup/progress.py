"""Terminal progress of a run: simulated time, real-time factor and events so far."""

from __future__ import annotations

import sys
import time


class ProgressBar:
    """A one-line bar on stderr when it is a terminal; a line every 10 % otherwise."""

    def __init__(self, total_s: float, enabled: bool = True, width: int = 30, stream=None):
        self.total_s = max(total_s, 1e-9)
        self.enabled = enabled
        self.width = width
        self.stream = stream or sys.stderr
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self._last_draw = 0.0
        self._last_decile = -1
        self._line = ""

    def update(self, sim_s: float, wall_s: float, events: int = 0, phase: str = "") -> None:
        if not self.enabled:
            return
        frac = min(1.0, max(0.0, sim_s / self.total_s))
        rtf = sim_s / wall_s if wall_s > 0 else 0.0
        filled = int(frac * self.width)
        bar = "#" * filled + "-" * (self.width - filled)
        extra = f"  phase {phase}" if phase else ""
        self._line = (
            f"[{bar}] {sim_s:7.2f}/{self.total_s:.2f} s sim  {rtf:5.2f}x real time"
            f"  {events} events{extra}"
        )
        now = time.monotonic()
        if self.tty:
            if now - self._last_draw >= 0.1 or frac >= 1.0:
                self.stream.write("\r" + self._line)
                self.stream.flush()
                self._last_draw = now
        else:
            decile = int(frac * 10)
            if decile > self._last_decile:
                self._last_decile = decile
                self.stream.write(self._line + "\n")
                self.stream.flush()

    def finish(self) -> None:
        if self.enabled and self.tty and self._line:
            self.stream.write("\r" + self._line + "\n")
            self.stream.flush()
