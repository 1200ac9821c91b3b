"""docs/cli.md from the command line's own parser: every command's usage and options.

    python -m s4g_drake.cli_docs --out docs/cli.md

The page is written from `s4g_drake.cli.build_parser()`, the parser `s4g-drake` itself runs, so it
says what `--help` says; tests/test_cli_docs.py fails when the committed page differs from what this
writes. Defaults that are paths inside the repository are shown relative to it, and usage lines are
wrapped at a fixed width, so the page does not depend on the machine or the terminal.
"""

from __future__ import annotations

import argparse
import functools
import sys
from pathlib import Path

from s4g_drake import REPO_ROOT
from s4g_drake.cli import build_parser

USAGE_WIDTH = 100
COMMAND = "python -m s4g_drake.cli_docs --out docs/cli.md"


def _subcommands(parser: argparse.ArgumentParser) -> list[tuple[str, str, argparse.ArgumentParser]]:
    """(name, one-line help, parser) of each subcommand, in the order they were added."""
    for action in parser._actions:
        if isinstance(action, argparse._SubParsersAction):
            helps = {choice.dest: choice.help or "" for choice in action._choices_actions}
            return [(name, helps.get(name, ""), sub) for name, sub in action.choices.items()]
    return []


def _value(value: object) -> str:
    """A default as the page shows it: repository paths relative to the repository."""
    if isinstance(value, Path):
        try:
            return value.resolve().relative_to(REPO_ROOT).as_posix()
        except ValueError:
            return value.as_posix()
    if isinstance(value, (list, tuple)):
        return " ".join(_value(v) for v in value)
    return str(value)


def _metavar(action: argparse.Action) -> str:
    """What follows the option string, as argparse's usage writes it."""
    if action.nargs == 0:
        return ""
    if action.metavar is not None:
        names = action.metavar
    elif action.choices is not None:
        names = "{" + ",".join(str(c) for c in action.choices) + "}"
    else:
        names = action.dest if not action.option_strings else action.dest.upper()
    if isinstance(action.nargs, int):
        parts = list(names) if isinstance(names, tuple) else [names] * action.nargs
        return " ".join(parts)
    name = names[0] if isinstance(names, tuple) else names
    return {None: name, "?": f"[{name}]", "*": f"[{name} ...]", "+": f"{name} [{name} ...]"}.get(action.nargs, name)


def _help(action: argparse.Action, prog: str) -> str:
    text = action.help or ""
    if "%" in text:
        params = {**vars(action), "prog": prog, "default": _value(action.default)}
        text = text % params
    return " ".join(text.split())


def _default(action: argparse.Action) -> str:
    if action.required:
        return "required"
    if action.nargs == 0 or action.default in (None, argparse.SUPPRESS, [], ()):
        return ""
    return f"`{_value(action.default)}`"


def _code(text: str) -> str:
    """Text safe in a code span inside a table cell (GitHub reads an escaped pipe there as a pipe)."""
    return text.replace("|", "\\|")


def _cell(text: str) -> str:
    """Text safe in a Markdown table cell: pipes and angle brackets escaped."""
    return text.replace("|", "\\|").replace("<", "\\<").replace(">", "\\>")


def _usage(sub: argparse.ArgumentParser) -> str:
    sub.formatter_class = functools.partial(argparse.HelpFormatter, width=USAGE_WIDTH)
    return sub.format_usage().strip()


def _command_section(name: str, summary: str, sub: argparse.ArgumentParser) -> list[str]:
    lines = [f"## `s4g-drake {name}`", ""]
    if summary:
        lines += [_cell(summary), ""]
    lines += ["```", _usage(sub), "```", ""]
    actions = [a for a in sub._actions if not isinstance(a, argparse._HelpAction)]
    positionals = [a for a in actions if not a.option_strings]
    optionals = [a for a in actions if a.option_strings]
    if positionals:
        lines += ["| argument | description |", "|---|---|"]
        for action in positionals:
            invocation = _metavar(action)
            lines.append(f"| `{_code(invocation)}` | {_cell(_help(action, sub.prog))} |")
        lines.append("")
    if optionals:
        lines += ["| option | default | description |", "|---|---|---|"]
        for action in optionals:
            invocation = " ".join(filter(None, [", ".join(action.option_strings), _metavar(action)]))
            lines.append(f"| `{_code(invocation)}` | {_code(_default(action))} | {_cell(_help(action, sub.prog))} |")
        lines.append("")
    return lines


def render(parser: argparse.ArgumentParser | None = None) -> str:
    """The whole page as Markdown."""
    parser = parser or build_parser()
    commands = _subcommands(parser)
    lines = ["# `s4g-drake` commands", "",
             f"Generated from the parser by `{COMMAND}`; do not edit by hand. Every command also prints this with "
             "`--help`. A bad value gets one line on stderr and exit status 2 (docs/reliability.md).", "",
             "| command | what it does |", "|---|---|"]
    lines += [f"| [`{name}`](#s4g-drake-{name}) | {_cell(summary)} |" for name, summary, _ in commands]
    lines.append("")
    for name, summary, sub in commands:
        lines += _command_section(name, summary, sub)
    return "\n".join(lines).rstrip() + "\n"


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(prog="python -m s4g_drake.cli_docs", description=__doc__.splitlines()[0])
    parser.add_argument("--out", type=Path, default=None, help="write the page here (default: stdout)")
    args = parser.parse_args(argv)
    page = render()
    if args.out is None:
        sys.stdout.write(page)
    else:
        args.out.write_text(page, encoding="utf-8")
        print(f"-> {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
