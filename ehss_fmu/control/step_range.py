"""The communication steps each sampled controller is measured stable in (default gains).

Every controller is designed for one sample period (1 ms). ``tools/step_range.py``
measures, per algorithm, the range of steps in which the in-process loop
(:func:`ehss_fmu.loop.simulate`, Jacobi, nominal plant, default gains) stays stable on
all four of the paper's references (no state reaches its bound, mean steady error at
most twice that at 1 ms), and the smallest step above it from which one of them
diverges (a state leaves its bound or stops being finite). Measured with::

    PYTHONPATH=. python3 tools/step_range.py

The controller FMU checks its step against this table at its first ``fmi2DoStep``
(:func:`check_step`): outside the stable range it warns (fmi2Warning), from the
diverging step on it refuses (fmi2Error) when the gains are the defaults the table was
measured with (with other gains it warns, as nothing is known about them).
"""

from __future__ import annotations

from dataclasses import dataclass

from .gains import ALGORITHMS


@dataclass(frozen=True)
class StepRange:
    """Measured step range of one algorithm [s]."""

    lo: float  #: smallest grid step measured stable [s]
    hi: float  #: largest grid step measured stable [s]
    diverges_from: float | None  #: smallest grid step above ``hi`` that diverges [s]


#: Output of ``tools/step_range.py`` (grid 0.1-20 ms; 2 s runs; four references).
STEP_RANGES: dict[str, StepRange] = {
    "ndo_anc": StepRange(0.0001, 0.0015, 0.002),
    "anc": StepRange(0.0001, 0.001, 0.0015),
    "bc": StepRange(0.0001, 0.001, 0.0015),
    "smc": StepRange(0.0001, 0.001, 0.0015),
    "pid": StepRange(0.0001, 0.001, 0.0015),
}
assert set(STEP_RANGES) == set(ALGORITHMS)


def check_step(algorithm: str, h: float, default_gains: bool = True) -> tuple[str, str] | None:
    """``('error' | 'warning', message)`` for a step ``h`` [s] outside the measured range.

    None inside it. ``default_gains`` says whether the controller runs the gains the
    range was measured with; only then is a step known to diverge refused.
    """
    rng = STEP_RANGES[algorithm]
    inside = rng.lo * (1 - 1e-9) <= h <= rng.hi * (1 + 1e-9)
    if inside:
        return None
    span = f"stable range {rng.lo:g} s to {rng.hi:g} s with the default gains"
    diverges = rng.diverges_from is not None and h >= rng.diverges_from * (1 - 1e-9)
    if diverges and default_gains:
        return (
            "error",
            f"communication step h = {h:g} s: {algorithm} with its default gains diverges "
            f"from h = {rng.diverges_from:g} s on ({span}; tools/step_range.py); use a step "
            "in the stable range",
        )
    why = "diverges there with the default gains" if diverges else "is untested there"
    return (
        "warning",
        f"communication step h = {h:g} s is outside the {span} ({algorithm} {why}; "
        f"tools/step_range.py): the sampled loop may be unstable",
    )

