"""The Python user's path: one ``import lt3d``, objects with short reprs and tidy tables, arguments
checked with a sentence, and report objects that write what the CLI writes.
"""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest

import lt3d
from lt3d.errors import LT3DError


@pytest.fixture(scope="module")
def example():
    return lt3d.example_tables(n_samples=12, seed=3)


@pytest.fixture(scope="module")
def fused_report(example):
    pipeline = lt3d.Filter.from_preset("nuscenes-lt3d", radius_m=4.0) | lt3d.Rescore()
    result = pipeline(example.lidar, lt3d.Evidence(rgb=example.rgb, boxes2d=example.boxes2d, cameras=example.cameras))
    report = lt3d.evaluate(
        example.gt, result.table, "nuscenes-lt3d", frames=example.frames, bike_racks=example.bike_racks
    )
    return pipeline, result, report


def test_import_lt3d_is_light_and_names_the_common_path():
    code = (
        "import sys, lt3d\nheavy = [m for m in ('numpy', 'pyarrow', 'torch', 'matplotlib') if m in sys.modules]\n"
        "print(heavy)\nlt3d.Filter, lt3d.evaluate\nprint('pyarrow' in sys.modules)"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True).stdout.split("\n")
    assert out[0] == "[]" and out[1] == "True"  # nothing heavy until a name is used
    from lt3d.eval.evaluate import evaluate
    from lt3d.fusion.filter import Filter

    assert lt3d.Filter is Filter and lt3d.evaluate is evaluate
    assert {"read_table", "read_gt", "Filter", "Rescore", "LateFusion", "evaluate", "sweep_radii"} <= set(dir(lt3d))
    with pytest.raises(AttributeError, match="no attribute 'nope'"):
        _ = lt3d.nope


def test_filter_rescore_evaluate_to_a_frame_from_one_import(fused_report):
    pl = pytest.importorskip("polars", reason="polars is in the dev extra")
    _, _, report = fused_report
    frame = report.table("polars")
    assert frame.columns[:5] == ["class", "group", "num_gt", "num_pred", "ap"]
    summary = report.summary
    assert frame["class"].to_list() == list(summary["mean_dist_aps"])
    np.testing.assert_allclose(frame["ap"].to_numpy(), list(summary["mean_dist_aps"].values()))
    np.testing.assert_allclose(frame["ap_2m"].to_numpy(), [v["2.0"] for v in summary["label_aps"].values()])
    # The group column follows the taxonomy; a group's mAP is the mean over its classes with GT.
    many = frame.filter((pl.col("group") == "Many") & (pl.col("num_gt") > 0))["ap"].mean()
    assert many == pytest.approx(report.groups["Many"])
    pandas = report.table("pandas")
    assert list(pandas["class"]) == frame["class"].to_list()
    with pytest.raises(LT3DError, match="to must be one of arrow, pandas, polars"):
        report.table("excel")


def test_every_public_object_has_a_short_repr(example, fused_report, tmp_path):
    from lt3d.eval.image.summary import Eval2DReport

    pipeline, result, report = fused_report
    sweep = lt3d.sweep_radii(
        example.lidar, example.rgb, example.gt, example.frames, "nuscenes-lt3d", [1, 2, 4], workers=1
    )
    classes = tuple(f"class_{i}" for i in range(18))
    report2d = Eval2DReport(
        {
            "ap": dict.fromkeys(classes, 0.5),
            "ap50": dict.fromkeys(classes, 0.7),
            "groups": {"All": {"ap": 0.5, "ap50": 0.7}},
            "num_gt": dict.fromkeys(classes, 3),
            "num_images": 60,
            "num_pred": 900,
        },
        np.zeros((10, 101, 18)),
        classes,
    )
    objects = [
        example,
        example.lidar,
        pipeline,
        result,
        *result.summaries,
        report,
        sweep,
        report2d,
        lt3d.read_gt,  # a function: its repr is Python's
    ]
    for obj in objects:
        assert len(repr(obj)) <= 1000, (type(obj).__name__, len(repr(obj)))
    assert repr(report).startswith("EvalReport(nuscenes-lt3d: mAP ")
    assert repr(sweep).startswith("SweepResult(radii 1, 2, 4 m; best ")
    assert "filter: kept" in repr(result.summaries[0])
    assert report2d.table().column("ap50").to_pylist() == [0.7] * 18


def test_wrong_argument_types_are_one_sentence(example):
    with pytest.raises(LT3DError, match="evaluate: pred must be an lt3d Table .*not a str"):
        lt3d.evaluate(example.gt, "cp.parquet")
    with pytest.raises(LT3DError, match="the protocol is a name .* not a int"):
        lt3d.evaluate(example.gt, example.lidar, 3)
    with pytest.raises(LT3DError, match="unknown protocol 'kitti'"):
        lt3d.evaluate(example.gt, example.lidar, "kitti")
    with pytest.raises(LT3DError, match="Evidence: rgb must be a boxes3d table, not frames"):
        lt3d.Evidence(rgb=example.frames)
    with pytest.raises(LT3DError, match="sweep_radii: radii must be one or more finite radii"):
        lt3d.sweep_radii(example.lidar, example.rgb, example.gt, example.frames, "nuscenes-lt3d", [float("inf")])
    sweep = lt3d.sweep_radii(example.lidar, example.rgb, example.gt, example.frames, "nuscenes-lt3d", [2], workers=1)
    with pytest.raises(LT3DError, match="radius_m must be a number of metres, not a SweepResult .*best_radius_m"):
        lt3d.Filter(radius_m=sweep)
    with pytest.raises(LT3DError, match="classes is a list of class names, not the string 'car'"):
        lt3d.Filter(classes="car")
    best = sweep.best_radius_m
    assert best is None or best == 2.0
    assert lt3d.Filter(radius_m=2.0 if best is None else best).radius_m == 2.0


@pytest.mark.slow  # the default tier stays under 3 minutes; CI's long tier runs it
def test_reports_write_what_the_cli_writes(example, fused_report, tmp_path):
    _, _, report = fused_report
    written = report.write(tmp_path / "report", plots="summary", plot_format="svg")
    names = sorted(p.relative_to(tmp_path / "report").as_posix() for p in written)
    assert "metrics_summary.json" in names and "plots/ap_by_class.svg" in names
    assert not any(n.endswith("_pr.svg") for n in names)  # per-class curves only with plots="all"
    assert all(p.is_file() for p in written)
    assert json.loads((tmp_path / "report" / "metrics_summary.json").read_text())["mean_ap"] == pytest.approx(
        report.mean_ap
    )
    with pytest.raises(LT3DError, match="plots must be one of none, summary, all"):
        report.write(tmp_path / "again", plots="some")

    sweep = lt3d.sweep_radii(
        example.lidar, example.rgb, example.gt, example.frames, radii=[1, 4], workers=1, title="simulated, 12 samples"
    )
    files = sweep.write(tmp_path / "sweep")
    assert [p.name for p in files] == ["sweep.csv", "sweep.json", "best_radii.json", "sweep_map.png"]
    rows = (tmp_path / "sweep" / "sweep.csv").read_text().splitlines()
    assert rows[1].startswith("none,") and len(rows) == 4
    table = sweep.table()
    assert table.column("radius_m").to_pylist() == [None, 1.0, 4.0]
    # The same figure options as report.write: plot_format and dpi, checked before writing.
    assert sweep.write(tmp_path / "sweep_pdf", plot_format="pdf")[-1].name == "sweep_map.pdf"
    with pytest.raises(LT3DError, match="plot dpi must be an integer"):
        sweep.write(tmp_path / "sweep_bad", dpi=10)
    assert not (tmp_path / "sweep_bad").exists()
    assert json.loads((tmp_path / "sweep" / "sweep.json").read_text())["best_radius_overall"] == sweep.best_radius_m


def test_the_lazy_names_are_visible_to_type_checkers():
    """lt3d's names load on first use (PEP 562); its ``if TYPE_CHECKING:`` block imports each one
    from the module it loads from, so editors and mypy see the same names (checked on the source).
    """
    import ast
    import inspect

    import lt3d

    tree = ast.parse(inspect.getsource(lt3d))
    block = next(n for n in tree.body if isinstance(n, ast.If) and ast.unparse(n.test) == "TYPE_CHECKING")
    seen = {alias.asname or alias.name: (node.module, alias.name) for node in block.body for alias in node.names}
    renamed = lt3d._RENAMED
    assert seen == {name: (module, renamed.get(name, name)) for name, module in lt3d._LAZY.items()}
    for name in lt3d._LAZY:
        assert getattr(lt3d, name) is not None


def _as_gt_dir(ex):
    from lt3d.data.gt2d import project_gt_2d
    from lt3d.tables.gt_dir import GTDir

    gt2d = project_gt_2d(ex.gt, ex.cameras)
    truth = GTDir(gt=ex.gt, frames=ex.frames, cameras=ex.cameras, bike_racks=ex.bike_racks, gt2d=gt2d)
    return truth, {"frames": ex.frames, "bike_racks": ex.bike_racks}


def test_evaluate_and_sweep_accept_a_gt_dir(example):
    """One GTDir (what read_gt returns) is GT enough for evaluate and sweep_radii, which give what
    they give for its tables passed one by one; a table passed beside a GTDir that holds its own
    is refused.
    """
    from lt3d.fusion.calibration_fit import fit_platt

    ex = example
    truth, parts = _as_gt_dir(ex)

    one = lt3d.evaluate(truth, ex.lidar, "nuscenes-lt3d")
    apart = lt3d.evaluate(ex.gt, ex.lidar, "nuscenes-lt3d", **parts)
    assert one.summary["mean_ap"] == apart.summary["mean_ap"] and one.summary["label_aps"] == apart.summary["label_aps"]

    swept = lt3d.sweep_radii(ex.lidar, ex.rgb, truth, radii=(1.0, 3.0), workers=1)
    swept_apart = lt3d.sweep_radii(ex.lidar, ex.rgb, ex.gt, radii=(1.0, 3.0), workers=1, **parts)
    assert swept.csv() == swept_apart.csv()
    with pytest.raises(LT3DError, match=r"^evaluate: `gt` is a GTDir, which holds its own frames; pass `frames`"):
        lt3d.evaluate(truth, ex.lidar, "nuscenes-lt3d", frames=ex.frames)
    with pytest.raises(LT3DError, match=r"^fit_platt: `gt` is a GTDir, which holds its own gt2d"):
        fit_platt(
            lt3d.LateFusion(), ex.lidar, lt3d.Evidence(boxes2d=ex.boxes2d, cameras=ex.cameras), truth, gt2d=truth.gt2d
        )


@pytest.mark.slow
def test_the_calibration_fits_accept_a_gt_dir():
    """The same for fit_platt, fit_coordinate and fit_thresholds (each fit takes seconds)."""
    from dataclasses import replace

    from lt3d.fusion.calibration_fit import fit_coordinate, fit_platt, fit_thresholds

    ex = lt3d.example_tables(n_samples=6, seed=3)
    truth, parts = _as_gt_dir(ex)
    gt2d = truth.gt2d
    late = lt3d.LateFusion.from_preset("lt3d-lf")
    evidence = lt3d.Evidence(boxes2d=ex.boxes2d, cameras=ex.cameras)
    assert fit_platt(late, ex.lidar, evidence, truth) == fit_platt(late, ex.lidar, evidence, ex.gt, gt2d=gt2d, **parts)
    kw = {"max_steps": 1}
    assert fit_coordinate(late, ex.lidar, evidence, truth, **kw) == fit_coordinate(
        late, ex.lidar, evidence, ex.gt, **parts, **kw
    )
    thresholds = replace(late, min_lidar_score_per_class={"car": 0.1})
    assert fit_thresholds(thresholds, ex.lidar, evidence, truth, **kw) == fit_thresholds(
        thresholds, ex.lidar, evidence, ex.gt, **parts, **kw
    )
