"""What the paper reports, and the labels it uses, for tables and figures."""

from __future__ import annotations

from collections.abc import Iterable

from ..control.gains import ALGORITHMS
from ..signals import SIGNALS

#: The paper's reported reduction of mean error relative to PID [%].
PAPER_REDUCTION = {"ndo_anc": 53.0, "bc": 40.0, "smc": 30.0, "anc": 15.0}
#: The paper's name of each algorithm.
LABELS = {"ndo_anc": "NDO-ANC", "anc": "ANC", "bc": "BC", "smc": "SMC", "pid": "PID"}


def check_selection(references: Iterable[str], controllers: Iterable[str]) -> None:
    """``ValueError`` naming the first unknown reference or controller and the allowed."""
    for r in references:
        if r not in SIGNALS:
            raise ValueError(f"reference {r!r} is unknown; allowed: {', '.join(SIGNALS)}")
    for c in controllers:
        if c not in ALGORITHMS:
            raise ValueError(f"controller {c!r} is unknown; allowed: {', '.join(ALGORITHMS)}")
