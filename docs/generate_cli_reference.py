"""Write docs/cli.md from the ``--help`` of every command, so the reference cannot drift.

Run: ``.venv/bin/python docs/generate_cli_reference.py`` (``--check`` exits 1 when out of date).
"""

from __future__ import annotations

import sys
from pathlib import Path

import click

from handtrack.cli import cli

OUT = Path(__file__).with_name("cli.md")


def help_text(command: click.Command, name: str, parent: click.Context | None = None) -> str:
    with click.Context(command, info_name=name, parent=parent, terminal_width=88,
                       max_content_width=88) as ctx:
        return command.get_help(ctx)


def render() -> str:
    parts = ["# Command reference\n",
             "Generated from `--help` by `docs/generate_cli_reference.py`; do not edit by hand.\n"]
    root = click.Context(cli, info_name="handtrack", terminal_width=88, max_content_width=88)
    parts.append("## handtrack\n\n```\n" + help_text(cli, "handtrack") + "\n```\n")
    for name in sorted(cli.commands):
        parts.append(f"## handtrack {name}\n\n```\n" + help_text(cli.commands[name], name, root) + "\n```\n")
    return "\n".join(parts)


def main() -> int:
    text = render()
    if "--check" in sys.argv[1:]:
        return 0 if OUT.exists() and OUT.read_text() == text else 1
    OUT.write_text(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
