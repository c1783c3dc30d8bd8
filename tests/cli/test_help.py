"""Help texts: each default stated once, every method listed, an example per subcommand that parses, --version."""

from __future__ import annotations

import argparse
import re
import shlex

import pytest

import vobench
from vobench.cli import EXAMPLES, SUBCOMMANDS, build_parser, main
from vobench.methods import REGISTRY

# A rendered statement of a default: the formatter's "(default: X)" or a hand-written "default: X".
_DEFAULT = re.compile(r"\(default:|\bdefault:", re.IGNORECASE)


def _parsers(parser: argparse.ArgumentParser, path=()):
    """(path, parser) of ``parser`` and every nested subparser."""
    yield path, parser
    for action in parser._actions:  # noqa: SLF001 - argparse exposes no public walk
        if isinstance(action, argparse._SubParsersAction):  # noqa: SLF001
            for name, sub in action.choices.items():
                yield from _parsers(sub, (*path, name))


def _option_blocks(help_text: str) -> list[str]:
    """The rendered help of each option: from its '  -x/--xx' line up to the next option line."""
    blocks, current = [], None
    for line in help_text.splitlines():
        if re.match(r"^  \S", line):
            current = [line]
            blocks.append(current)
        elif current is not None and line.startswith("   "):
            current.append(line.strip())
        else:
            current = None
    return [" ".join(b) for b in blocks]


@pytest.mark.parametrize("command", list(SUBCOMMANDS))
def test_no_help_states_a_default_twice(command):
    parsers = list(_parsers(build_parser(command)))
    checked = 0
    for path, parser in parsers:
        if path and path[0] != command:
            continue
        for block in _option_blocks(parser.format_help()):
            assert len(_DEFAULT.findall(block)) <= 1, f"vobench {' '.join(path)}: {block}"
            assert "(default: None)" not in block and "(default: False)" not in block, block
            checked += 1
    assert checked > 2


def test_formatter_appends_a_default_that_is_not_written():
    table = next(p for path, p in _parsers(build_parser("table")) if path == ("table",)).format_help()
    assert "(default: 10000)" in table and "(default: sequence)" in table
    assert "--allow-incomplete" in table and "(default: False)" not in table


@pytest.mark.parametrize("command", list(SUBCOMMANDS))
def test_every_subcommand_has_an_example_that_parses(command):
    sub = next(p for path, p in _parsers(build_parser(command)) if path == (command,))
    text = sub.format_help()
    assert f"example:\n  {EXAMPLES[command]}" in text
    argv = shlex.split(EXAMPLES[command])
    assert argv[:2] == ["vobench", command]
    build_parser(command).parse_args(argv[1:])  # raises SystemExit if the example does not parse


def test_method_choices_listed():
    run_help = next(p for path, p in _parsers(build_parser("run")) if path == ("run",)).format_help()
    train_help = next(p for path, p in _parsers(build_parser("train")) if path == ("train",)).format_help()
    for name in REGISTRY:
        assert name in run_help
    for name in ("deepvo", "mcfusion", "ekf"):
        assert name in train_help.split("options:")[0]  # in the usage line's choices


def test_version(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--version"])
    assert exc.value.code == 0
    assert capsys.readouterr().out.strip() == f"vobench {vobench.__version__}"
