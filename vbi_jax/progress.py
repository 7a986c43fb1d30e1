"""A one-line progress report with an ETA, on stderr, for long work (sweeps, tunings, studies)."""

from __future__ import annotations

import sys
import time


class Progress:
    """``update(done)`` rewrites one line ``label [####    ] done/total unit, elapsed, eta`` on a
    terminal (one line per update elsewhere, at most every ``every`` seconds); shown once the work
    has run for ``after`` seconds (``enabled``: ``True`` always, ``False`` never, ``None`` after
    ``after``)."""

    def __init__(self, total: int, label: str = "sweep", unit: str = "runs", enabled: bool | None = None,
                 after: float = 2.0, every: float = 5.0, stream=None):
        self.total, self.label, self.unit, self.enabled = total, label, unit, enabled
        self.after, self.every = after, every
        self.stream = stream or sys.stderr
        self.tty = getattr(self.stream, "isatty", lambda: False)()
        self.start = time.perf_counter()
        self.shown = False
        self.last = -float("inf")

    def update(self, done: int) -> None:
        now = time.perf_counter()
        elapsed = now - self.start
        if self.enabled is False or (self.enabled is None and elapsed < self.after) or self.total <= 0:
            return
        if not self.tty and done < self.total and now - self.last < self.every:
            return
        self.last = now
        frac = done / self.total
        eta = f"eta {elapsed / frac - elapsed:.0f} s" if frac > 0 else "eta ?"
        line = (f"{self.label} [{'#' * int(30 * frac):<30}] {done}/{self.total} {self.unit}, "
                f"{elapsed:.1f} s, {eta}")
        self.stream.write(("\r" + line) if self.tty else (line + "\n"))
        self.stream.flush()
        self.shown = True

    def close(self) -> None:
        if self.shown and self.tty:
            self.stream.write("\n")
            self.stream.flush()
