"""Progress of a long job: a tqdm bar with ETA on a terminal, a line per 10 % in logs."""

from __future__ import annotations

import math
import sys
import time
from typing import Any

from tqdm import tqdm

#: Log lines (non-terminal streams) every this fraction of the job.
LOG_STEP = 0.1
#: Nothing is shown before a job has run this long [s]: a short run needs no progress.
DELAY = 2.0


class Progress:
    """Callable with the fraction done (0..1); writes to ``stream`` (default stderr).

    The clock starts at the first call (the job's start, after its set-up), and nothing
    is written until the job has run ``delay`` seconds: then a terminal gets a tqdm bar
    and any other stream (CI logs, files) a line per 10 % with the elapsed time and an
    ETA from the rate since the first call.

    Parameters
    ----------
    label : str
        What is running.
    stream : file, optional
        Where to write (default stderr).
    total : int, optional
        Number of items the fraction counts (shown as ``done/total``).
    delay : float, optional
        Seconds of running before anything is shown (default :data:`DELAY`).
    """

    def __init__(
        self, label: str, stream: Any = None, total: int | None = None, delay: float = DELAY
    ):
        if not delay >= 0:
            raise ValueError(f"delay = {delay!r} s is outside the allowed range [0, inf)")
        self.label = label
        self.stream = stream or sys.stderr
        self.total = total
        self.delay = delay
        self.first: tuple[float, float] | None = None  # (time, fraction) of the first call
        self.tty = bool(getattr(self.stream, "isatty", lambda: False)())
        self.logged = 0
        self.bar: tqdm | None = None

    def __call__(self, fraction: float) -> None:
        now = time.perf_counter()
        if self.first is None:
            self.first = (now, fraction)
        if self.tty:
            self._bar(fraction)
            return
        step = math.floor(fraction / LOG_STEP + 1e-9)
        elapsed = now - self.first[0]
        if step <= self.logged or elapsed < self.delay:
            return
        # Logs (CI) get a line per 10 %, not a carriage-return animation.
        self.logged = step
        done = fraction - self.first[1]
        eta = elapsed * (1 - fraction) / done if done > 0 else float("nan")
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
                total=total,
                desc=self.label,
                file=self.stream,
                unit="run",
                bar_format=fmt,
                delay=self.delay,
            )
        self.bar.update(round(fraction * total) - self.bar.n)
        if fraction >= 1.0:
            self.bar.close()
