"""The ``ehss`` command line: every option of every subcommand says what it is."""

from __future__ import annotations

import argparse
import re
from pathlib import Path

import pytest

import ehss_fmu
from ehss_fmu.cli import build_parser, main

ROOT = Path(__file__).resolve().parents[1]


def subcommands() -> dict[str, argparse.ArgumentParser]:
    parser, _ = build_parser()
    (sub,) = (a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return dict(sub.choices)


def options(name: str) -> list[argparse.Action]:
    return [a for a in subcommands()[name]._actions if not isinstance(a, argparse._HelpAction)]


@pytest.mark.parametrize("name", sorted(subcommands()))
def test_every_option_has_help_with_its_default_and_choices(name: str) -> None:
    """A help line per option, naming the default (where one is set) and the choices."""
    sub = subcommands()[name]
    text = sub.format_help()
    for action in options(name):
        label = "/".join(action.option_strings) or action.dest
        assert action.help and action.help != argparse.SUPPRESS, f"{name} {label}: no help"
        shown = sub._get_formatter()._expand_help(action)
        if action.default not in (None, False, []):
            assert f"default: {action.default}" in shown, f"{name} {label}: {shown!r}"
        elif action.required and not action.option_strings:
            pass  # a required positional (ehss identify DATA.csv) has no default to show
        else:  # no value set: the help says what happens without the option
            assert action.nargs == 0 or "default" in shown, f"{name} {label}: {shown!r}"
        for choice in action.choices or ():
            assert str(choice) in text, f"{name} {label}: choice {choice} not shown"


def test_unknown_choice_is_refused_with_the_allowed_ones(capsys) -> None:
    with pytest.raises(SystemExit) as stop:
        main(["run", "--algorithm", "lqr"])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "invalid choice: 'lqr'" in err and "ndo_anc" in err


def test_the_changelog_heads_with_the_version_of_pyproject() -> None:
    """The newest CHANGELOG.md entry is the version pyproject.toml declares, and the
    installed package reports it (a bump in one place only fails here)."""
    pyproject = (ROOT / "pyproject.toml").read_text()
    declared = re.search(r'^version = "([^"]+)"$', pyproject, re.M).group(1)
    entries = re.findall(
        r"^## \[([^\]]+)\] - \d{4}-\d{2}-\d{2}$", (ROOT / "CHANGELOG.md").read_text(), re.M
    )
    assert entries and entries[0] == declared
    assert len(entries) == len(set(entries))
    assert ehss_fmu.__version__ == declared
