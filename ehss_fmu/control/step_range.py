"""The communication steps each sampled controller is measured stable in (default gains).

Every controller is designed for one sample period (1 ms). ``tools/step_range.py``
measures, per algorithm, the range of steps in which the in-process loop
(:func:`ehss_fmu.loop.simulate`, Jacobi, nominal plant, default gains, 2 s) stays stable
on all four of the paper's references (no state reaches its bound, mean steady error at
most twice that at 1 ms), and the nearest grid steps outside it at which one of them
diverges (a state leaves its bound or stops being finite). Measured with::

    PYTHONPATH=. python3 tools/step_range.py

The controller FMU checks its step against this table at its first ``fmi2DoStep``
(:func:`check_step`): outside the stable range it warns (fmi2Warning); at or beyond a
diverging step it refuses (fmi2Error) when the gains are the defaults the table was
measured with (with other gains it warns, as nothing is known about them).
"""

from __future__ import annotations

from dataclasses import dataclass

from .gains import ALGORITHMS

#: Relative tolerance on the table's steps (a step of 1e-3 computed as 0.001000000001).
_TOL = 1e-9


@dataclass(frozen=True)
class StepRange:
    """Measured step range of one algorithm [s]."""

    lo: float  #: smallest grid step measured stable [s]
    hi: float  #: largest grid step measured stable [s]
    diverges_above: float | None  #: smallest diverging grid step above ``hi`` [s]
    diverges_below: float | None = None  #: largest diverging grid step below ``lo`` [s]


#: Output of ``tools/step_range.py`` (grid 0.1-20 ms, four references, 2 s each).
STEP_RANGES: dict[str, StepRange] = {
    "ndo_anc": StepRange(0.0001, 0.001, 0.003, None),
    "anc": StepRange(0.0001, 0.001, 0.0015, None),
    "bc": StepRange(0.0001, 0.001, 0.0015, None),
    "smc": StepRange(0.0001, 0.001, 0.0015, None),
    "pid": StepRange(0.001, 0.006, 0.008, 0.0005),
}
if set(STEP_RANGES) != set(ALGORITHMS):  # pragma: no cover - a table out of date
    raise RuntimeError("STEP_RANGES must list every algorithm: rerun tools/step_range.py")


def check_step(algorithm: str, h: float, default_gains: bool = True) -> tuple[str, str] | None:
    """``('error' | 'warning', message)`` for a step ``h`` [s] outside the measured range.

    None inside it. ``default_gains`` says whether the controller runs the gains the
    range was measured with; only then is a step known to diverge refused.
    """
    rng = STEP_RANGES.get(algorithm)
    if rng is None:  # the experiment (excite): no loop designed for one step
        return None
    if rng.lo * (1 - _TOL) <= h <= rng.hi * (1 + _TOL):
        return None
    span = f"stable range {rng.lo:g} s to {rng.hi:g} s with the default gains"
    above = rng.diverges_above is not None and h >= rng.diverges_above * (1 - _TOL)
    below = rng.diverges_below is not None and h <= rng.diverges_below * (1 + _TOL)
    if (above or below) and default_gains:
        where = (
            f"from h = {rng.diverges_above:g} s up"
            if above
            else f"at h = {rng.diverges_below:g} s and below"
        )
        return (
            "error",
            f"communication step h = {h:g} s: {algorithm} with its default gains diverges "
            f"{where} ({span}; measured with tools/step_range.py); use a step in the "
            "stable range",
        )
    why = "diverges there with the default gains" if above or below else "is untested there"
    return (
        "warning",
        f"communication step h = {h:g} s is outside the {span} ({algorithm} {why}; "
        "measured with tools/step_range.py): the sampled loop may be unstable",
    )
