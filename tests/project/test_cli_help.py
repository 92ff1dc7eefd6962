"""``python -m examples.vehicle COMMAND --help``: every option has a help text that shows its default."""

import argparse

import pytest

from examples.vehicle import cli


def _subparsers():
    parser = cli.build_parser()
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices


def _options():
    for name, sub in _subparsers().items():
        for action in sub._actions:
            if action.option_strings and action.help is not argparse.SUPPRESS and action.dest != "help":
                yield pytest.param(sub, action, id=f"{name} {action.option_strings[0]}")


def _rendered(sub, action) -> str:
    """The ``--help`` block of one option, on one line."""
    formatter = sub._get_formatter()
    return " ".join(formatter._format_action(action).split())


@pytest.mark.parametrize(("sub", "action"), _options())
def test_every_option_has_help_and_its_default(sub, action):
    assert action.help, f"{action.option_strings[0]} has no help text"
    if not action.required and action.default is not None:
        assert "default" in _rendered(sub, action)


@pytest.mark.parametrize(
    ("command", "option", "expected"),
    [
        ("train-estimator", "--epochs", "--epochs EPOCHS training epochs (default: 8)"),
        ("report", "--title", "--title TITLE title of the markdown file (default: Vehicle closed-loop results)"),
        ("simulate", "--episodes", "--episodes EPISODES number of episodes (default 100)"),   # stated by its command
        ("reproduce", "--full", "--full the reference training schedule instead of the shipped one (default: False)"),
        ("evaluate", "--out", "--out OUT output directory (created if needed)"),             # required: no default
    ],
)
def test_help_lines(command, option, expected):
    sub = _subparsers()[command]
    action = next(a for a in sub._actions if option in a.option_strings)
    assert _rendered(sub, action) == expected
