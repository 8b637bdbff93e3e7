"""``ehss generate``: the committed generated files, from the core's dataclasses.

``ssp/`` (the SSD and the ``.ssv`` sets) and the variable tables in the docs are
generated here; ``--check`` (run by a test) reports any file that has drifted.
"""

from __future__ import annotations

import sys
from pathlib import Path

from ..control.gains import NDO_ANC_GROUPS
from . import ssp
from .controller_variables import controller_groups, controller_table
from .plant_variables import plant_table
from .variables import Variable, markdown

#: The FMU variables whose table is grouped by role (NDO_ANC_GROUPS), not listed flat.
_GROUPED_PREFIX = controller_groups()["gains:ndo_anc"][1]


def ndo_anc_parameters_markdown(table: list[Variable]) -> str:
    """NDO-ANC's parameters of ``table``, one subsection per group of NDO_ANC_GROUPS: what
    the group is, which of its parameters a user sets, and its variable table."""
    by_name = {v.name: v for v in table}
    parts = []
    for group in NDO_ANC_GROUPS:
        names = [_GROUPED_PREFIX + name for name in group.fields]
        user = ", ".join(f"`{_GROUPED_PREFIX}{name}`" for name in group.user_set)
        if not user:
            who = "All of them are design constants."
        elif len(group.user_set) == len(group.fields):
            who = "All of them are set by the user."
        else:
            who = f"Set by the user: {user}; the others are design constants."
        table_text = markdown([by_name[n] for n in names])
        parts.append(f"### {group.title}\n\n{group.summary}\n\n{who}\n\n{table_text}")
    return "\n\n".join(parts)


def generated_files(root: Path) -> dict[Path, str]:
    """Every committed generated file and its content: ``ssp/`` and the variable tables
    between ``<!-- KEY:start/end -->`` markers in ``README.md`` and ``docs/`` (KEY:
    ``plant-variables``, ``controller-variables`` without NDO-ANC's parameters, and
    ``ndo-anc-parameters``, those grouped by role)."""
    files = {root / "ssp" / name: text for name, text in ssp.sources().items()}
    for page in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        if not page.exists():
            continue
        text = original = page.read_text()
        controller = controller_table()
        flat = [v for v in controller if not v.name.startswith(_GROUPED_PREFIX)]
        for key, body in (
            ("plant-variables", markdown(plant_table())),
            ("controller-variables", markdown(flat)),
            ("ndo-anc-parameters", ndo_anc_parameters_markdown(controller)),
        ):
            start, end = f"<!-- {key}:start -->", f"<!-- {key}:end -->"
            if start in text and end in text:
                head, rest = text.split(start, 1)
                _, tail = rest.split(end, 1)
                text = f"{head}{start}\n{body}\n{end}{tail}"
        if text != original or ":start -->" in text:
            files[page] = text
    return files


def generate_command(root: Path, check: bool) -> int:
    """Regenerate (or, with ``check``, only compare) ssp/ and the variable tables."""
    stale = []
    for path, text in generated_files(root).items():
        if path.exists() and path.read_text() == text:
            continue
        stale.append(path)
        if not check:
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(text)
            print(f"wrote {path}")
    if check:
        for path in stale:
            print(f"stale: {path} (run 'ehss generate')", file=sys.stderr)
        return 1 if stale else 0
    return 0
