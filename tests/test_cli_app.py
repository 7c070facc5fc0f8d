"""The command table that lets ``lt3d-fuse`` load a command's module only when it runs: it lists
every registered command, in its module, with the command's own one-line help.
"""

from __future__ import annotations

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


def test_a_command_imports_only_its_own_module():
    code = (
        "import sys\n"
        "from lt3d.cli import main\n"
        "try:\n"
        "    main(['filter', '--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(sorted(m for m in sys.modules if m.startswith('lt3d.cli.') and m.endswith(('_cmd', '_cmds'))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    assert out.strip().splitlines()[-1] == "['lt3d.cli.fusion_cmds']"


def test_the_command_list_loads_no_command_module():
    code = (
        "import sys\n"
        "from lt3d.cli import main\n"
        "try:\n"
        "    main(['--help'])\n"
        "except SystemExit:\n"
        "    pass\n"
        "print(sorted(m for m in sys.modules if m.startswith('lt3d.cli.') and m.endswith(('_cmd', '_cmds'))))\n"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout
    lines = out.strip().splitlines()
    assert lines[-1] == "[]"
    assert all(name in out for name in COMMANDS)
