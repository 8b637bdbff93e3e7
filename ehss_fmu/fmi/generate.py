"""``ehss generate``: the committed generated files, from the core's dataclasses.

``ssp/`` (the SSD and the ``.ssv`` sets) and the variable tables in the docs are
generated here; ``--check`` (run by a test) reports any file that has drifted.
"""

from __future__ import annotations

import sys
from pathlib import Path

from . import ssp
from .controller_variables import controller_table
from .plant_variables import plant_table
from .variables import markdown


def generated_files(root: Path) -> dict[Path, str]:
    """Every committed generated file and its content: ``ssp/`` and the variable tables
    between ``<!-- plant-variables:start/end -->`` markers in ``README.md`` and ``docs/``."""
    files = {root / "ssp" / name: text for name, text in ssp.sources().items()}
    for page in [root / "README.md", *sorted((root / "docs").glob("*.md"))]:
        if not page.exists():
            continue
        text = original = page.read_text()
        for key, table in (("plant", plant_table()), ("controller", controller_table())):
            start, end = f"<!-- {key}-variables:start -->", f"<!-- {key}-variables:end -->"
            if start in text and end in text:
                head, rest = text.split(start, 1)
                _, tail = rest.split(end, 1)
                text = f"{head}{start}\n{markdown(table)}\n{end}{tail}"
        if text != original or "-variables:start -->" in text:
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
