"""Figures (matplotlib, headless): tracking, error and control input of one or more runs."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib
import numpy as np

matplotlib.use("Agg")  # headless: figures go to files
import matplotlib.pyplot as plt


def pyplot():
    """matplotlib.pyplot with the headless backend."""
    return plt


def tracking_figure(
    runs: Mapping[str, Mapping[str, np.ndarray]],
    path: Path | str,
    title: str = "",
    filter_signals: Mapping[str, np.ndarray] | None = None,
) -> Path:
    """Plot (a) y and y_d, (b) e = y - y_d, (c) u for each run; (d) optionally the filter.

    ``runs`` maps a label to arrays ``t`` [s], ``y`` [m], ``y_d`` [m], ``u`` [V].
    ``filter_signals`` (keys ``t``, ``q2``, ``dbeta``) adds panel (d): the second-order
    filter's derivative estimate against the numerically differentiated virtual control.
    """
    plt = pyplot()
    n = 4 if filter_signals is not None else 3
    fig, axes = plt.subplots(n, 1, figsize=(9, 2.6 * n), sharex=True)
    first = next(iter(runs.values()))
    axes[0].plot(first["t"], first["y_d"] * 1e3, "k--", lw=1.2, label="reference $y_d$")
    for label, r in runs.items():
        axes[0].plot(r["t"], r["y"] * 1e3, lw=0.9, label=label)
        axes[1].plot(r["t"], (r["y"] - r["y_d"]) * 1e3, lw=0.9, label=label)
        axes[2].plot(r["t"], r["u"], lw=0.8, label=label)
    axes[0].set_ylabel("(a) position [mm]")
    axes[1].set_ylabel("(b) error $y - y_d$ [mm]")
    axes[2].set_ylabel("(c) control $u$ [V]")
    axes[0].legend(loc="upper right", fontsize=7, ncol=3)
    if filter_signals is not None:
        f = filter_signals
        axes[3].plot(f["t"], f["dbeta"], "k", lw=1.0, label=r"numerical $d\beta_1/dt$")
        axes[3].plot(f["t"], f["q2"], "r--", lw=1.0, label=r"filter estimate $q_{2}$")
        # Scale to the run after the start-up spike of the first samples.
        late = f["t"] >= min(0.1, 0.5 * f["t"][-1])
        span = max(np.max(np.abs(f["dbeta"][late])), np.max(np.abs(f["q2"][late])), 1e-12)
        axes[3].set_ylim(-1.15 * span, 1.15 * span)
        axes[3].set_ylabel("(d) filter [1/s]")
        axes[3].legend(loc="upper right", fontsize=7)
    axes[-1].set_xlabel("time [s]")
    for ax in axes:
        ax.grid(True, alpha=0.3)
    if title:
        fig.suptitle(title)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)
    return path
