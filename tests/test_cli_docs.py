"""docs/cli.md is what the parser says now."""

from __future__ import annotations

import argparse
from pathlib import Path

from s4g_drake import REPO_ROOT
from s4g_drake.cli import build_parser
from s4g_drake.cli_docs import COMMAND, render

PAGE = REPO_ROOT / "docs" / "cli.md"


def test_the_committed_page_is_what_the_generator_writes():
    assert PAGE.read_text(encoding="utf-8") == render(), f"docs/cli.md is out of date with s4g_drake/cli.py: run `{COMMAND}`"


def test_the_page_names_every_command_and_option():
    page = render()
    parser = build_parser()
    commands = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction)).choices
    for name, sub in commands.items():
        assert f"## `s4g-drake {name}`" in page
        for action in sub._actions:
            for option in action.option_strings:
                if option not in ("-h", "--help"):
                    assert f"`{option}" in page, (name, option)


def test_repository_paths_are_shown_relative_and_usage_does_not_follow_the_terminal(monkeypatch):
    monkeypatch.setenv("COLUMNS", "40")
    narrow = render()
    monkeypatch.setenv("COLUMNS", "250")
    assert render() == narrow
    assert str(REPO_ROOT) not in narrow
    assert "`sims/workcell.yaml`" in narrow and "`models/checkpoints/s4g_cpu.pt`" in narrow
    assert all(len(line) <= 100 for block in narrow.split("```")[1::2] for line in block.splitlines())


def test_the_generator_writes_the_page(tmp_path: Path):
    from s4g_drake.cli_docs import main

    out = tmp_path / "cli.md"
    assert main(["--out", str(out)]) == 0
    assert out.read_text(encoding="utf-8") == render()
