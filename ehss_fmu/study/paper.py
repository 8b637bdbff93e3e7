"""What the paper reports, and the labels it uses, for tables and figures."""

from __future__ import annotations

#: The paper's reported reduction of mean error relative to PID [%].
PAPER_REDUCTION = {"ndo_anc": 53.0, "bc": 40.0, "smc": 30.0, "anc": 15.0}
#: The paper's name of each algorithm.
LABELS = {"ndo_anc": "NDO-ANC", "anc": "ANC", "bc": "BC", "smc": "SMC", "pid": "PID"}
