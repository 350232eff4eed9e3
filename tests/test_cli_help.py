"""The command line's help: every default stated, each verb's own usage on a bad argument, and the README's
command summary checked against the parsers."""

import argparse
import re
from pathlib import Path

import pytest

from vkfpos_filter.cli import VERBS, build_parser, main

README = Path(__file__).resolve().parents[1] / "README.md"


def _verb_parsers():
    (subparsers,) = (a for a in build_parser()._actions if isinstance(a, argparse._SubParsersAction))
    return subparsers.choices


def _options(parser):
    return [a for a in parser._actions if a.option_strings and a.help != argparse.SUPPRESS and a.dest != "help"]


def test_every_option_with_a_default_states_it():
    missing = [
        f"{verb} {action.option_strings[-1]}"
        for verb, parser in _verb_parsers().items()
        for action in _options(parser)
        if action.default not in (None, False) and "default" not in (action.help or "")
    ]
    assert not missing, missing


def test_a_bad_argument_prints_the_verbs_usage(capsys):
    with pytest.raises(SystemExit):
        main(["eval", "a.tum", "b.tum", "--no-such-option"])
    err = capsys.readouterr().err
    assert err.startswith("usage: vkfpos eval") and "unrecognized arguments: --no-such-option" in err


def _summary():
    """verb -> its line(s) in the README's command summary."""
    text = README.read_text()
    block = re.search(r"## Command line\n\n```bash\n(.*?)```", text, re.S).group(1)
    lines = {}
    for line in re.sub(r"\\\n\s*", " ", block).splitlines():
        match = re.match(r"vkfpos (\w+)", line)
        if match:
            lines[match.group(1)] = line
    return lines, text


def test_the_readme_command_summary_lists_every_verb_and_option():
    """Each option is on its verb's line, or (the shared filter and association groups) the line says
    "[filter options]" / "[association options]" and the README names the option elsewhere."""
    lines, text = _summary()
    assert sorted(lines) == sorted(VERBS)
    for verb, parser in _verb_parsers().items():
        for action in _options(parser):
            group = getattr(action.container, "title", None)
            if group in ("filter", "association") and f"[{group} options]" in lines[verb]:
                assert action.option_strings[-1] in text, f"the README does not describe {action.option_strings}"
                continue
            on_line = any(re.search(rf"{re.escape(f)}\b", lines[verb]) for f in action.option_strings)
            assert on_line, f"the README's `vkfpos {verb}` line lacks {action.option_strings[-1]}"
        for flag in re.findall(r"(?<![\w-])(--?[a-z][a-z-]*)", lines[verb]):
            assert any(flag in a.option_strings for a in _options(parser)), f"README: vkfpos {verb} has no {flag}"
