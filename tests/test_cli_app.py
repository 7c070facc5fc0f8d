"""The command table that lets ``lt3d-fuse`` load a command's module only when it runs: it lists
every registered command, in its module, with the command's own one-line help.
"""

from __future__ import annotations

import ast
import subprocess
import sys

from typer._click.utils import make_default_short_help

from lt3d.cli.app import COMMANDS, all_commands, app


def test_the_table_is_the_commands():
    commands = all_commands()  # imports every command module
    registered = {info.name or info.callback.__name__.replace("_", "-") for info in app.registered_commands}
    assert set(COMMANDS) == registered
    for name, entry in COMMANDS.items():
        command = commands[name]
        assert command is not None, name
        assert command.callback.__module__ == entry.module, name
        for limit in (40, 62, 1000):  # the widths --help shortens to, and none
            assert make_default_short_help(entry.short_help, limit) == command.get_short_help_str(limit), name


def command_modules_after(argv: list[str]) -> tuple[list[str], str]:
    """The command modules imported in a fresh interpreter by ``lt3d-fuse ARGV``, and its stdout."""
    code = (
        "import sys\n"
        "from lt3d.cli import main\n"
        "try:\n"
        f"    main({argv!r})\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(sorted(m for m in sys.modules if m.startswith('lt3d.cli.') and m.endswith(('_cmd', '_cmds'))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    return ast.literal_eval(out.strip().splitlines()[-1]), out


def test_a_command_imports_only_its_own_module():
    assert command_modules_after(["filter", "--help"])[0] == ["lt3d.cli.fusion_cmds"]


def test_the_command_list_loads_no_command_module():
    modules, out = command_modules_after(["--help"])
    assert modules == []
    assert all(name in out for name in COMMANDS)
