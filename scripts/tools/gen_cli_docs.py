"""Write the CLI reference (docs/cli.md) from the typer app itself, so it cannot drift.

Every command: its help text and a table of its options (flags and metavar, default, help), as
the command defines them. ``tests/test_docs.py`` fails when the committed page differs from what this
script writes.

Usage: python scripts/tools/gen_cli_docs.py [--check]
"""

from __future__ import annotations

import argparse
import re
import sys
from pathlib import Path

DOC = Path(__file__).resolve().parents[2] / "docs" / "cli.md"


def _cell(text: object) -> str:
    return " ".join(str(text).split()).replace("|", "\\|")


def _default(param) -> str:
    if param.required:
        return "required"
    if getattr(param, "is_flag", False):
        return "on" if param.default else "off"
    if param.default is None or callable(param.default):
        return ""
    return f"`{getattr(param.default, 'value', param.default)}`"


def cli_markdown() -> str:
    """The reference page: typer's own help record of every option (flags with their metavar,
    help), and the default as the command defines it.
    """
    from lt3d.cli.app import all_commands

    commands = all_commands()
    lines = [
        "# CLI reference",
        "",
        "Generated from the command definitions by `python scripts/tools/gen_cli_docs.py`; "
        "`lt3d-fuse COMMAND --help` prints the same.",
        "",
    ]
    for name in sorted(commands):
        command = commands[name]
        if command.hidden:
            continue
        ctx = command.make_context(name, ["--help"], resilient_parsing=True)
        lines += [f"## `lt3d-fuse {name}`", "", (command.help or "").strip(), ""]
        records = [(p, p.get_help_record(ctx)) for p in command.params if p.name != "help"]
        records = [(p, r) for p, r in records if r is not None]
        if records:
            lines += ["| option | default | help |", "|---|---|---|"]
            for param, (flags, text) in records:
                # The default has its own column.
                text = re.sub(r"\s*\[(required|default: [^\]]*)\]", "", text).strip()
                lines.append(f"| `{_cell(flags)}` | {_default(param)} | {_cell(text)} |")
            lines.append("")
    return "\n".join(lines).rstrip() + "\n"


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--check", action="store_true", help="exit 1 when docs/cli.md is out of date")
    args = parser.parse_args()
    text = cli_markdown()
    if args.check:
        if not DOC.is_file() or DOC.read_text() != text:
            print(f"{DOC} is out of date: run python scripts/tools/gen_cli_docs.py", file=sys.stderr)
            sys.exit(1)
        return
    DOC.write_text(text)
    print(f"wrote {DOC}")


if __name__ == "__main__":
    main()
