"""The command line's help: every default stated, each verb's own usage on a bad argument, and the README's
command summary checked against the parsers."""

import argparse
import re

import pytest
from _helpers import ROOT

from vkfpos_filter.cli import VERBS, build_parser, main

README = ROOT / "README.md"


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
        if match:  # a verb may have several lines (run INPUT, run --camera)
            lines[match.group(1)] = lines.get(match.group(1), "") + " " + line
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


def test_verbose_logs_what_is_read_and_matched_and_warnings_show_without_it(tmp_path, capsys):
    rows = "1.0 0 0 0 0 0 0 1\n1.0 0.1 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 1\n3.0 0 0 0 0 0 0 1\n"
    (tmp_path / "est.tum").write_text(rows)
    (tmp_path / "gt.tum").write_text(rows.replace("0.1", "0"))
    assert main(["eval", str(tmp_path / "est.tum"), str(tmp_path / "gt.tum")]) == 0
    err = capsys.readouterr().err
    assert "vkfpos eval: warning: " in err and "1 repeated timestamps" in err and "info" not in err
    assert main(["-v", "eval", str(tmp_path / "est.tum"), str(tmp_path / "gt.tum")]) == 0
    err = capsys.readouterr().err
    assert "vkfpos eval: info: read 4 poses from" in err and "info: matched 4 frames" in err


def test_an_association_failure_names_ground_truth_and_estimate_in_order(tmp_path, capsys):
    (tmp_path / "est.tum").write_text("100.0 0 0 0 0 0 0 1\n101.0 0 0 0 0 0 0 1\n")
    (tmp_path / "gt.tum").write_text("1.0 0 0 0 0 0 0 1\n2.0 0 0 0 0 0 0 1\n")
    assert main(["eval", str(tmp_path / "est.tum"), str(tmp_path / "gt.tum")]) == 1
    err = capsys.readouterr().err
    assert "the ground truth spans [1.000, 2.000] s, the estimate [100.000, 101.000] s" in err


def test_a_single_synthetic_sequence_is_a_test_sequence(tmp_path, capsys):
    assert main(["synth", str(tmp_path / "d"), "--frames", "2", "--sequences", "1", "--size", "16x12"]) == 0
    assert (tmp_path / "d" / "TestSplit.txt").read_text() == "sequence1\n"
    assert (tmp_path / "d" / "TrainSplit.txt").read_text() == ""
