"""A one-line progress bar with ETA on a terminal, a line per quarter in logs."""

from __future__ import annotations

import sys
import time
from typing import Any


class Progress:
    """Callable with the fraction done (0..1); writes to ``stream`` (default stderr)."""

    def __init__(self, label: str, stream: Any = None):
        self.label = label
        self.stream = stream or sys.stderr
        self.start = time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.last = -1.0

    def __call__(self, fraction: float) -> None:
        elapsed = time.perf_counter() - self.start
        eta = elapsed * (1 - fraction) / fraction if fraction > 0 else float("nan")
        if not self.tty:
            # Logs (CI) get a line per quarter, not a carriage-return animation.
            if fraction < 1.0 and fraction - self.last < 0.25:
                return
            self.last = fraction
            self.stream.write(
                f"{self.label}: {100 * fraction:5.1f} % after {elapsed:.1f} s, ETA {eta:.1f} s\n"
            )
            self.stream.flush()
            return
        bar = "#" * int(30 * fraction)
        self.stream.write(f"\r{self.label} [{bar:<30}] {100 * fraction:5.1f} %  ETA {eta:5.1f} s ")
        if fraction >= 1.0:
            self.stream.write("\n")
        self.stream.flush()
