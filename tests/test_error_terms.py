"""Library errors name parameters, the CLI its flags (#44 §4): the translation by hand-written
cases, a scan of the library's strings, and three errors raised from Python and from the CLI.
"""

import ast
import re
from pathlib import Path

import pytest

from lt3d.cli.terms import Flag, in_command_terms
from lt3d.errors import LT3DError

FLAGS = {
    "overwrite": Flag("--overwrite", takes_value=False),
    "ranges_m": Flag("--ranges"),
    "max_boxes_policy": Flag("--max-boxes-policy"),
    "test_flip": Flag("--test-flip", "--no-test-flip", takes_value=False),
}


@pytest.mark.parametrize(
    "library, command",
    [
        (
            "out.parquet already exists; pass `overwrite=True` to replace it",
            "out.parquet already exists; pass --overwrite to replace it",
        ),
        (
            "`ranges_m` needs at least two ascending edges, got 3.0",
            "--ranges needs at least two ascending edges, got 3.0",
        ),
        (
            "3 sample(s) crowded; pass `max_boxes_policy='truncate'` to keep the top",
            "3 sample(s) crowded; pass --max-boxes-policy truncate to keep the top",
        ),
        ("`test_flip=False` is the default", "--no-test-flip is the default"),
        # Advice to pass a parameter the command has no option for is left out, in brackets or as a clause.
        ("2 missing (pass `allow_missing_samples=True` to treat them as empty)", "2 missing"),
        ("2 missing; pass `allow_missing_samples=True` to treat them as empty", "2 missing"),
        (
            "trained on it. Evaluate elsewhere, or pass `allow_train_overlap=True` to score it (recorded)",
            "trained on it. Evaluate elsewhere",
        ),
        # A backticked name that is no option of the command stays as it was (a quoted field of a file).
        ("missing required field `token` - at `$[3]`", "missing required field `token` - at `$[3]`"),
        ("no folder inside; its table folder is t: pass `version='t'`)", "no folder inside; its table folder is t:)"),
    ],
)
def test_a_library_message_said_in_a_commands_flags(library, command):
    assert in_command_terms(library, FLAGS) == command


def test_plain_names_lose_their_backticks():
    assert in_command_terms("`train.epochs` must be >= 1; `a`", {}, plain=True) == "train.epochs must be >= 1; a"
    assert in_command_terms("`train.epochs` and `a`", {}, plain=False) == "`train.epochs` and `a`"


def _flag_strings(root: Path) -> list[str]:
    """Every string constant of the library (outside the CLI) that names a --flag, docstrings
    excepted; an argv element (the whole string one flag) and a command line to run (naming
    ``lt3d-fuse`` or ``torchrun``) are not advice about the caller's options.
    """
    found = []
    for path in sorted(root.rglob("*.py")):
        if path.relative_to(root).parts[0] == "cli":
            continue
        tree = ast.parse(path.read_text())
        docstrings = {
            id(node.body[0].value)
            for node in ast.walk(tree)
            if isinstance(node, (ast.Module, ast.ClassDef, ast.FunctionDef, ast.AsyncFunctionDef))
            and node.body
            and isinstance(node.body[0], ast.Expr)
        }
        in_fstrings = {id(part) for node in ast.walk(tree) if isinstance(node, ast.JoinedStr) for part in node.values}
        for node in ast.walk(tree):
            if isinstance(node, ast.JoinedStr):  # an f-string, read whole: its pieces joined by {}
                text = "{}".join(p.value for p in node.values if isinstance(p, ast.Constant))
            elif isinstance(node, ast.Constant) and isinstance(node.value, str) and id(node) not in in_fstrings:
                text = node.value
            else:
                continue
            if id(node) in docstrings:
                continue
            if re.fullmatch(r"--[a-z][a-z0-9-]*", text) or "lt3d-fuse " in text or "torchrun" in text:
                continue
            if re.search(r"(?<![\w-])--[a-z][a-z0-9-]+", text):
                found.append(f"{path}:{node.lineno}: {text!r}")
    return found


def test_no_library_message_names_a_commands_flag():
    import lt3d

    assert _flag_strings(Path(lt3d.__file__).parent) == []


def test_the_scan_finds_a_flag_in_a_message(tmp_path):
    (tmp_path / "m.py").write_text(
        'def f():\n    """Docs may say --this."""\n    raise ValueError("pass --radius 2")\n'
    )
    assert len(_flag_strings(tmp_path)) == 1


def test_three_errors_name_parameters_in_python_and_flags_on_the_command_line(tmp_path, run_cli, small_tables):
    from lt3d.convert.formats import read_table
    from lt3d.eval.evaluate import evaluate
    from lt3d.files import check_file_output

    out = tmp_path / "out.parquet"
    out.write_bytes(b"kept")
    with pytest.raises(LT3DError, match=r"already exists; pass `overwrite=True` to replace it"):
        check_file_output(out, [], overwrite=False)
    odd = tmp_path / "boxes.unknown"
    odd.write_bytes(b"x")
    with pytest.raises(LT3DError, match=r"cannot tell the format from the extension .*; pass `fmt`$"):
        read_table(odd)
    t = small_tables
    from lt3d.tables.gt_dir import read_gt_dir

    gt_dir = read_gt_dir(t / "gt")
    lidar = read_table(t / "lidar.parquet")
    with pytest.raises(LT3DError, match=r"^`ranges_m` needs at least two ascending edges, got 30.0,20.0$"):
        evaluate(gt_dir.gt, lidar, frames=gt_dir.frames, ranges_m=(30, 20))

    code, _, err = run_cli("convert", t / "lidar.parquet", "-o", out)
    assert code == 1 and "already exists; pass --overwrite to replace it" in err and out.read_bytes() == b"kept"
    code, _, err = run_cli("convert", odd, "-o", tmp_path / "x.parquet")
    assert code == 1 and err.strip().endswith("; pass --from"), err
    code, _, err = run_cli(
        "eval", "--gt", t / "gt", "--pred", t / "lidar.parquet", "--ranges", "30,20", "-o", tmp_path / "e"
    )
    assert code == 1 and "error: --ranges needs at least two ascending edges, got 30.0,20.0" in err, err
    # A command without the option is not told to pass it: info reads any table but has no --from.
    code, _, err = run_cli("info", odd)
    assert code == 1 and "cannot tell the format" in err and "fmt" not in err and "--from" not in err, err
