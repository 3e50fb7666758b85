"""The CLI reference is generated from the config and matches `stackrl train --help`."""

from __future__ import annotations

import dataclasses
import re
import sys
from pathlib import Path

import pytest

from stackrl.algos.config import Config
from stackrl.cli import COMMANDS, main
from stackrl.experiments.clidoc import field_docs, render

ROOT = Path(__file__).parents[1]


@pytest.mark.golden
def test_committed_cli_reference_is_the_generated_one():
    committed, generated = (ROOT / "docs" / "cli.md").read_text(), render()
    if sys.version_info[:2] != (3, 11):
        # argparse formats --help differently across Python versions; the committed file is
        # Python 3.11's (the Makefile's and CI's), so elsewhere only the part before the
        # --help texts is compared (test_the_reference_holds_every_command_s_help still runs).
        cut = "## The other commands"
        committed, generated = committed.split(cut)[0], generated.split(cut)[0]
    assert committed == generated, (
        "docs/cli.md is stale: run python -m stackrl.experiments.clidoc > docs/cli.md"
    )


def test_the_reference_holds_every_command_s_help():
    # Each section holds its own command's usage and flags, not an empty or another's block.
    sections = render().split("### `stackrl ")[1:]
    assert sorted(s.split("`")[0] for s in sections) == sorted(c for c in COMMANDS if c != "train")
    for section in sections:
        command = section.split("`")[0]
        assert f"usage: stackrl {command} [-h]" in section, command
    compare = next(s for s in sections if s.startswith("compare`"))
    assert "--no-aggregate" in compare and "--pair PAIR" in compare


def test_every_field_and_its_help_text_appear_in_train_help(capsys, monkeypatch):
    monkeypatch.setenv("COLUMNS", "400")
    assert main(["train", "--help"]) == 0
    help_text = " ".join(re.sub(r"[│╭╮╰╯─]", " ", capsys.readouterr().out).split())
    docs = field_docs()
    for f in dataclasses.fields(Config):
        assert f"--{f.name.replace('_', '-')}" in help_text, f.name
        assert docs[f.name] in help_text, (f.name, docs[f.name])


def test_every_command_has_help_and_none_shows_an_escaped_percent_sign(capsys, monkeypatch):
    # argparse %-formats argument help but prints a description as written, so a "%%" meant
    # for the one shows up doubled in the other.
    monkeypatch.setenv("COLUMNS", "400")
    for command in COMMANDS:
        assert main([command, "--help"]) == 0, command  # main returns a parser's exit code
        out = capsys.readouterr().out
        assert "usage" in out.lower(), command
        assert "%%" not in out, (command, out)


def test_top_level_help_lists_every_command_with_flags_it_has(capsys, monkeypatch):
    # `stackrl --help` (also the reference's synopsis) names each command once, in order, and
    # every flag its one-line synopsis shows is one that command's --help has.
    from stackrl.cli import USAGE

    assert main(["--help"]) == 0 and capsys.readouterr().out == USAGE
    rows = [line.split(None, 1) for line in USAGE.split("commands:\n")[1].splitlines()]
    assert [name for name, _ in rows] == list(COMMANDS)
    monkeypatch.setenv("COLUMNS", "400")
    for name, what in rows:
        assert main([name, "--help"]) == 0, name
        help_text = capsys.readouterr().out
        for flag in re.findall(r"--[a-z][a-z-]*", what):
            assert re.search(rf"{flag}(?![\w-])", help_text), (name, flag)
    assert "`stackrl --help`" in render() and USAGE.rstrip("\n") in render()


def test_list_names_every_algorithm_and_what_a_family_changes_in_a_preset(capsys):
    from stackrl.algos.config import ALGOS, HYPER_PRESETS, resolve

    assert main(["list"]) == 0
    out = capsys.readouterr().out
    lines = out.splitlines()
    for name, preset in ALGOS.items():
        assert any(line.split()[:2] == ["algo", name] for line in lines), name
        assert preset.summary in out, name
    # Under the standard preset, the SAC family's own step size and warm-up, as resolve gives
    # them (they differ from the preset's own, which the preset's line shows).
    sac, base = resolve("sac", "standard"), HYPER_PRESETS["standard"]
    assert sac.critic_lr != base["critic_lr"] and sac.start_steps != base["start_steps"]
    family_line = lines[lines.index(next(x for x in lines if x.startswith("preset  standard"))) + 1]
    assert "the sac family:" in family_line
    assert f"critic_lr {sac.critic_lr:g}" in family_line
    assert f"start_steps {sac.start_steps:g}" in family_line
