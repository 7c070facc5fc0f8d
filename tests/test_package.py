"""Packaging contracts: no torch on the light paths, the CLI entry points work."""

import subprocess
import sys


def test_light_imports_and_help_do_not_import_torch():
    code = ("import sys, lt3d, lt3d.fusion, lt3d.eval, lt3d.tables, lt3d.data.nuscenes, lt3d.cli\n"
            "assert 'torch' not in sys.modules, 'torch was imported'\n")
    subprocess.run([sys.executable, "-c", code], check=True)
    help_code = ("import sys\nfrom lt3d.cli import main\n"
                 "try:\n    main(['--help'])\nexcept SystemExit:\n    pass\n"
                 "assert 'torch' not in sys.modules\n")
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
