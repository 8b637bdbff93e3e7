"""Progress of a long job: a tqdm bar with ETA on a terminal, a line per 10 % in logs."""

from __future__ import annotations

import math
import sys
import time
from typing import Any

from tqdm import tqdm

#: Log lines (non-terminal streams) every this fraction of the job.
LOG_STEP = 0.1


class Progress:
    """Callable with the fraction done (0..1); writes to ``stream`` (default stderr).

    Parameters
    ----------
    label : str
        What is running.
    stream : file, optional
        Where to write (default stderr). A terminal gets a tqdm bar; anything else (CI
        logs, files) gets one line per 10 % with the elapsed time and the ETA.
    total : int, optional
        Number of items the fraction counts (shown on the bar as ``done/total``).
    """

    def __init__(self, label: str, stream: Any = None, total: int | None = None):
        self.label = label
        self.stream = stream or sys.stderr
        self.total = total
        self.start = time.perf_counter()
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.logged = 0
        self.bar: tqdm | None = None

    def __call__(self, fraction: float) -> None:
        if self.tty:
            self._bar(fraction)
            return
        # Logs (CI) get a line per 10 %, not a carriage-return animation.
        step = math.floor(fraction / LOG_STEP + 1e-9)
        if step <= self.logged:
            return
        self.logged = step
        elapsed = time.perf_counter() - self.start
        eta = elapsed * (1 - fraction) / fraction if fraction > 0 else float("nan")
        count = f" ({round(fraction * self.total)}/{self.total})" if self.total else ""
        self.stream.write(
            f"{self.label}: {100 * fraction:5.1f} %{count} after {elapsed:.1f} s, ETA {eta:.1f} s\n"
        )
        self.stream.flush()

    def _bar(self, fraction: float) -> None:
        total = self.total or 100
        if self.bar is None:
            # Without a count: percent, elapsed and ETA (no meaningless rate).
            fmt = None if self.total else "{l_bar}{bar}| [{elapsed}<{remaining}]"
            self.bar = tqdm(
                total=total, desc=self.label, file=self.stream, unit="run", bar_format=fmt
            )
        self.bar.update(round(fraction * total) - self.bar.n)
        if fraction >= 1.0:
            self.bar.close()
