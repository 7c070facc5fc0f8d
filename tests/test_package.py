"""Packaging contracts: no torch on the light paths, the CLI entry points work."""

import subprocess
import sys

import pytest


def test_light_imports_and_help_do_not_import_torch():
    code = (
        "import sys, lt3d, lt3d.fusion, lt3d.eval, lt3d.tables, lt3d.data.nuscenes, lt3d.cli\n"
        "assert 'torch' not in sys.modules, 'torch was imported'\n"
    )
    subprocess.run([sys.executable, "-c", code], check=True)
    help_code = (
        "import sys\nfrom lt3d.cli import main\n"
        "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
        "assert 'torch' not in sys.modules\n"
    )
    out = subprocess.run([sys.executable, "-c", help_code], check=True, capture_output=True, text=True).stdout
    assert "filter" in out and "eval" in out and "synth" in out


def test_python_dash_m_lt3d():
    out = subprocess.run([sys.executable, "-m", "lt3d", "--help"], capture_output=True, text=True)
    assert out.returncode == 0 and "convert" in out.stdout


def test_usage_errors_exit_2_with_a_message(run_cli):
    code, out, err = run_cli("eval")
    assert code == 2 and "Missing option" in err and "Traceback" not in err
    code, out, err = run_cli("filter", "--lidar", "a.parquet", "--rgb", "b.parquet", "-o", "c.parquet", "--radius", "x")
    assert code == 2 and "Invalid value" in err


@pytest.mark.slow  # fresh interpreters: CI's long tier; the default tier stays under 3 minutes
def test_without_torch_the_light_commands_run_and_the_detectors_say_what_to_install(small_tables, tmp_path):
    """Torch is the optional 'detectors' extra. With it absent (blocked in sys.modules), eval and the
    fusion stages work and a detector command says what to install, in one line.
    """
    block = "import sys\nsys.modules['torch'] = None\nfrom lt3d.cli import main\nmain(sys.argv[1:])\n"
    d = small_tables

    def run(*args):
        return subprocess.run([sys.executable, "-c", block, *map(str, args)], capture_output=True, text=True)

    ok = run(
        "filter",
        "--lidar",
        d / "lidar.parquet",
        "--rgb",
        d / "rgb.parquet",
        "--radius",
        2,
        "-o",
        tmp_path / "f.parquet",
        "-q",
    )
    assert ok.returncode == 0, ok.stderr
    ok = run("eval", "--gt", d / "gt", "--pred", tmp_path / "f.parquet", "-o", tmp_path / "ev", "--no-plots", "-q")
    assert ok.returncode == 0, ok.stderr
    refused = run("train", "centerpoint", "--dataroot", tmp_path, "-o", tmp_path / "run")
    assert refused.returncode == 1 and "Traceback" not in refused.stderr, refused.stderr
    assert refused.stderr.strip() == (
        "error: this command runs the detectors, which need PyTorch: pip install "
        "'lt3d-fuse[detectors]' (the CPU wheel: pip install torch==2.13.0)"
    )


@pytest.mark.slow  # fresh interpreters: CI's long tier; the default tier stays under 3 minutes
def test_commands_do_not_import_pandas_and_to_pandas_still_works(small_tables, tmp_path):
    """Pyarrow imports pandas at its first array (0.2-0.4 s of start-up); the command line settles
    that probe without pandas. Checked in a fresh process: a filter and an eval leave pandas
    unimported, and a pandas conversion afterwards still works where pandas is installed.
    """
    import importlib.util

    d = small_tables
    code = (
        "import sys\nfrom lt3d.cli import main\n"
        "for argv in (sys.argv[1:10], sys.argv[10:]):\n"
        "    try:\n        main(argv)\n    except SystemExit as exc:\n        assert exc.code in (0, None), exc.code\n"
        "assert 'pandas' not in sys.modules, 'a command imported pandas'\n"
        "from lt3d.tables import read_parquet\n"
        "table = read_parquet(sys.argv[9])\n"
        "try:\n    import pandas\nexcept ImportError:\n    print('no pandas')\n"
        "else:\n    frame = table.to_pandas()\n    assert len(frame) == len(table) > 0\n"
        "    assert list(frame['score']) == list(table.col('score'))\n    print('to_pandas ok')\n"
    )
    argv = [
        "filter",
        "--lidar",
        d / "lidar.parquet",
        "--rgb",
        d / "rgb.parquet",
        "--radius",
        "2",
        "-o",
        tmp_path / "f.parquet",
        "eval",
        "--gt",
        d / "gt",
        "--pred",
        tmp_path / "f.parquet",
        "-o",
        tmp_path / "ev",
        "--no-plots",
        "-q",
    ]
    out = subprocess.run([sys.executable, "-c", code, *map(str, argv)], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    expected = "to_pandas ok" if importlib.util.find_spec("pandas") else "no pandas"
    assert out.stdout.strip().splitlines()[-1] == expected


@pytest.mark.slow
def test_a_training_in_a_fresh_process_imports_torch_dynamo(world, tmp_path):
    """The pandas block must not reach the detector commands: torch asks importlib.util.find_spec
    about pandas when the optimizer imports torch._dynamo, and an error there stops training. Run
    as a user runs it (a fresh process), since in-process tests have pandas imported already.
    """
    from helpers import FAST

    out = subprocess.run(
        [
            sys.executable,
            "-m",
            "lt3d",
            "train",
            "centerpoint",
            "--dataroot",
            str(world),
            "-o",
            str(tmp_path / "run"),
            *FAST[:2],
            "--epochs",
            "1",
            "--samples-per-epoch",
            "2",
            "--batch-size",
            "2",
            "--workers",
            "0",
        ],
        capture_output=True,
        text=True,
    )
    assert out.returncode == 0, out.stderr[-3000:]
    assert (tmp_path / "run" / "last.pt").is_file()


def test_pandas_block_is_limited_to_the_table_commands():
    """Inside the block of a table command ``import pandas`` fails; for any other command (the
    detector ones) nothing changes and find_spec answers; outside, nothing changes.
    """
    import importlib.util

    from lt3d.pandas_block import BLOCKED_FOR, command_of, pandas_blocked

    assert command_of(["--quiet", "filter", "--lidar", "x"]) == "filter" and command_of(["--help"]) is None
    assert {"train", "detect", "demo", "reproduce"}.isdisjoint(BLOCKED_FOR)
    code = (
        "import importlib.util, sys\nfrom lt3d.pandas_block import pandas_blocked\n"
        "with pandas_blocked('train'):\n    importlib.util.find_spec('pandas')\n"
        "with pandas_blocked('eval'):\n    try:\n        import pandas\n"
        "    except ImportError:\n        print('refused')\n"
        "    else:\n        print('imported')\n"
        "import pandas\nprint('after', pandas.__name__)\n"
    )
    if importlib.util.find_spec("pandas") is None:
        pytest.skip("pandas is not installed: there is nothing to block (CI installs it for the devkits)")
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True)
    assert out.returncode == 0, out.stderr
    assert out.stdout.split() == ["refused", "after", "pandas"]
    with pandas_blocked("train"):
        assert "pandas" in sys.modules or importlib.util.find_spec("pandas") is not None


# Import names of the distributions `pip install -e '.[dev]'` installs (pyproject.toml).
DEV_MODULES = {
    "numpy",
    "scipy",
    "cv2",
    "shapely",
    "pyarrow",
    "typer",
    "matplotlib",
    "msgspec",
    "numba",
    "rich",
    "torch",
    "pytest",
    "hypothesis",
    "pycocotools",
    "pandas",
    "_pytest",
    "tensorboard",
    "PIL",
    "ensemble_boxes",
    "lap",
    "submitit",
}
# Reference toolkits only CI's parity stage installs: imported by parity-marked tests alone.
REFERENCE_MODULES = {"nuscenes", "av2", "sklearn"}


def _imports(tree) -> list[tuple[str, object]]:
    """(root module, enclosing top-level node) of every import in a parsed file; a module of
    tests/support counts by its own name (``from support.devkit_bridge import`` -> devkit_bridge).
    """
    import ast

    found = []
    for top in tree.body:
        for node in ast.walk(top):
            if isinstance(node, ast.Import):
                found += [(_root(alias.name), top) for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                if node.module in ("support", "tests.support"):
                    found += [(alias.name, top) for alias in node.names]
                else:
                    found.append((_root(node.module), top))
    return found


def _root(module: str) -> str:
    parts = module.split(".")
    parts = parts[1:] if parts[0] == "tests" and len(parts) > 1 else parts
    return parts[1] if parts[0] == "support" and len(parts) > 1 else parts[0]


def _is_parity(tree, node) -> bool:
    import ast

    module_mark = any(
        isinstance(n, ast.Assign)
        and any(getattr(t, "id", "") == "pytestmark" for t in n.targets)
        and "parity" in ast.unparse(n.value)
        for n in tree.body
    )
    decorated = isinstance(node, (ast.FunctionDef, ast.ClassDef)) and any(
        "parity" in ast.unparse(d) for d in node.decorator_list
    )
    return module_mark or decorated


def test_every_module_the_tests_import_comes_with_the_dev_install():
    """A fresh `pip install -e '.[dev]'` runs the default tier: every module a test file imports
    is the standard library, lt3d, a tests/ helper or a dev dependency; a reference toolkit is
    imported only by parity-marked tests (directly, or through a helper that only they use).
    """
    import ast
    from pathlib import Path

    tests = Path(__file__).parent
    files = sorted([*tests.glob("*.py"), *tests.glob("support/*.py")])
    helpers = {p.stem for p in files if not p.stem.startswith("test_")}
    first_party = {"lt3d", "tests", "support", *(p.stem for p in files)}
    problems, reference_helpers = [], set()
    parsed = {p: ast.parse(p.read_text()) for p in files}
    for path, tree in parsed.items():
        for root, node in _imports(tree):
            if root in sys.stdlib_module_names or root in first_party or root in DEV_MODULES:
                continue
            if root in REFERENCE_MODULES:
                if path.stem in helpers:
                    reference_helpers.add(path.stem)
                elif not _is_parity(tree, node):
                    problems.append(f"{path.name}: imports {root} outside a parity-marked test")
                continue
            problems.append(f"{path.name}: imports {root}, which the dev install does not provide")
    for path, tree in parsed.items():
        if path.stem.startswith("test_"):
            for root, node in _imports(tree):
                if root in reference_helpers and not _is_parity(tree, node):
                    problems.append(f"{path.name}: uses the reference helper {root} outside a parity-marked test")
    assert not problems, problems
    assert reference_helpers == {"devkit_bridge"}  # the check sees the helper it guards


def _lt3d_import_graph() -> dict[str, set[str]]:
    """Module -> the lt3d modules it imports anywhere in its file (at the top, inside functions,
    under ``if TYPE_CHECKING``), read from the source with ``ast``.
    """
    import ast
    from pathlib import Path

    root = Path(__file__).resolve().parents[1]
    modules = {}
    for path in (root / "lt3d").rglob("*.py"):
        parts = path.relative_to(root).with_suffix("").parts
        modules[".".join(parts[:-1] if parts[-1] == "__init__" else parts)] = path
    graph: dict[str, set[str]] = {}
    for name, path in modules.items():
        targets = set()
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Import):
                targets |= {alias.name for alias in node.names}
            elif isinstance(node, ast.ImportFrom):
                assert node.level == 0, f"{path}: a relative import (lt3d imports absolutely; this reader relies on it)"
                base = node.module or ""
                # `from lt3d.detectors import registry` imports the module lt3d.detectors.registry
                targets |= {
                    f"{base}.{alias.name}" if f"{base}.{alias.name}" in modules else base for alias in node.names
                }
        graph[name] = {t for t in targets if t in modules and t != name}
    return graph


def test_no_lt3d_modules_import_each_other_in_a_circle():
    """The layers hold (docs/architecture.md): no circle of imports between lt3d's modules, type-only
    and function-level imports included. Circles found by Tarjan's strongly connected components.
    """
    graph = _lt3d_import_graph()
    # the reader sees top-level, function-level and type-only imports, and modules named by `from`
    assert "lt3d.cli.app" in graph["lt3d.cli.eval_cmd"]
    assert "lt3d.eval_files" in graph["lt3d.study.steps"]  # inside a method
    assert "lt3d.detectors.contract" in graph["lt3d.detectors.plugin"]  # under TYPE_CHECKING
    assert "lt3d.detectors.registry" in graph["lt3d.detectors.engine.checkpoint"]  # from lt3d.detectors import registry
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    circles = []

    def visit(node: str) -> None:
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for nxt in sorted(graph[node]):
            if nxt not in index:
                visit(nxt)
                low[node] = min(low[node], low[nxt])
            elif nxt in on_stack:
                low[node] = min(low[node], index[nxt])
        if low[node] == index[node]:
            component = []
            while True:
                member = stack.pop()
                on_stack.discard(member)
                component.append(member)
                if member == node:
                    break
            if len(component) > 1:
                circles.append(sorted(component))

    for node in sorted(graph):
        if node not in index:
            visit(node)
    assert not circles, circles


# The floors of docs/architecture.md, ground floor first: a module imports from its own floor or below.
FLOORS = (
    ("lt3d.errors", "lt3d.geometry", "lt3d.bev_iou", "lt3d.parallel", "lt3d.pandas_block"),
    ("lt3d.files", "lt3d.options", "lt3d.taxonomy"),
    ("lt3d.tables", "lt3d.plotting"),
    ("lt3d.cameras",),
    ("lt3d.eval", "lt3d.data"),
    ("lt3d.fusion", "lt3d.eval_files", "lt3d.convert", "lt3d.sim", "lt3d.detectors"),
    ("lt3d.study",),
    ("lt3d",),  # the package's lazy names (type-only imports of every floor)
    ("lt3d.cli", "lt3d.__main__"),
)


def _floor(module: str) -> int:
    matches = [
        (len(prefix), floor)
        for floor, prefixes in enumerate(FLOORS)
        for prefix in prefixes
        if module == prefix or module.startswith(prefix + ".")
    ]
    assert matches, f"{module} is on no floor of docs/architecture.md"
    return max(matches)[1]


def test_no_lt3d_module_imports_from_a_higher_floor():
    """docs/architecture.md's layers, checked on every import (type-only and function-level too)."""
    graph = _lt3d_import_graph()
    upward = sorted(
        f"{module} (floor {_floor(module) + 1}) imports {target} (floor {_floor(target) + 1})"
        for module, targets in graph.items()
        for target in targets
        if _floor(target) > _floor(module)
    )
    assert not upward, upward
