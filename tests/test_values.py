"""Numeric options are range-checked, NaN included: one line, exit 1, nothing written."""

import pytest


@pytest.mark.parametrize("option, value", [("--image-scale", "nan"), ("--beams", "0"), ("--clutter", "-5"),
                                           ("--appearance-similarity", "2"), ("--sweeps", "0"), ("--sweeps", "-1"),
                                           ("--tail-boost", "nan"), ("--range-noise", "-0.1")])
def test_synth_refuses_out_of_range_values(tmp_path, run_cli, option, value):
    code, _, err = run_cli("synth", "-o", tmp_path / "w", "--scenes", 1, option, value)
    assert code == 1 and f"invalid {option}" in err and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "w").exists()


@pytest.mark.parametrize("stage, kwargs", [("filter", {"min_rgb_score": float("nan")}),
                                           ("filter", {"radius_m": float("nan")}),
                                           ("rescore", {"up_factor": float("nan")}),
                                           ("rescore", {"iou_threshold": float("nan")}),
                                           ("latefusion", {"unmatched_factor": float("nan")})])
def test_stages_refuse_nan_parameters(stage, kwargs):
    from lt3d.errors import LT3DError
    from lt3d.fusion import Filter, LateFusion, Rescore

    cls = {"filter": Filter, "rescore": Rescore, "latefusion": LateFusion}[stage]
    with pytest.raises(LT3DError):
        cls(**kwargs)
