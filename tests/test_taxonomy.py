"""Taxonomies load as protocol.md states and refuse broken hierarchies."""

import json

import numpy as np
import pytest

from lt3d.errors import LT3DError
from lt3d.taxonomy import derive_groups, load_taxonomy


def test_builtin_taxonomies_match_protocol():
    lt3d = load_taxonomy("nuscenes-lt3d")
    assert len(lt3d.classes) == 18
    assert lt3d.coarse_classes == ("vehicle", "pedestrian", "movable")
    assert set(lt3d.groups["Few"]) == {
        "emergency_vehicle",
        "child",
        "police_officer",
        "stroller",
        "personal_mobility",
        "debris",
    }
    assert sum(len(g) for g in lt3d.groups.values()) == 18
    assert lt3d.class_range_m["debris"] == 30 and lt3d.class_range_m["stroller"] == 40
    assert lt3d.category_map["vehicle.emergency.police"] == "emergency_vehicle"
    assert "human.pedestrian.wheelchair" not in lt3d.category_map
    assert len(load_taxonomy("nuscenes").classes) == 10
    av2 = load_taxonomy("av2")
    assert len(av2.classes) == 26 and av2.range_metric == "3d"
    assert av2.parent["MESSAGE_BOARD_TRAILER"] == "MOVABLE"


def test_lca_distance_and_matrix():
    tax = load_taxonomy("nuscenes-lt3d")
    assert tax.lca_distance("child", "child") == 0
    assert tax.lca_distance("child", "adult") == 1
    assert tax.lca_distance("stroller", "adult") == 1
    assert tax.lca_distance("bicycle", "adult") == 2
    m = tax.lca_matrix
    i, j = tax.index("car"), tax.index("bicycle")
    assert m[i, j] == 1 and m[i, i] == 0 and m[i, tax.index("debris")] == 2
    assert (m == m.T).all()


def _write(tmp_path, spec):
    p = tmp_path / "tax.json"
    p.write_text(json.dumps(spec))
    return p


def test_hierarchy_listing_a_class_twice_fails(tmp_path):
    spec = {
        "name": "t",
        "classes": ["a", "b"],
        "hierarchy": {"x": ["a", "b"], "y": ["a"]},
        "class_range_m": {"a": 1, "b": 1},
    }
    with pytest.raises(LT3DError, match="lists class 'a' twice"):
        load_taxonomy(_write(tmp_path, spec))


def test_hierarchy_missing_a_class_fails(tmp_path):
    spec = {"name": "t", "classes": ["a", "b"], "hierarchy": {"x": ["a"]}, "class_range_m": {"a": 1, "b": 1}}
    with pytest.raises(LT3DError, match="misses classes: b"):
        load_taxonomy(_write(tmp_path, spec))


def test_user_taxonomy_file_loads(tmp_path):
    spec = {
        "name": "mine",
        "classes": ["a", "b", "c"],
        "hierarchy": {"x": ["a", "b"], "y": ["c"]},
        "class_range_m": {"a": 10, "b": 20, "c": 30},
        "groups": {"Many": ["a"], "Few": ["b", "c"]},
    }
    tax = load_taxonomy(_write(tmp_path, spec))
    assert tax.lca_distance("a", "b") == 1 and tax.lca_distance("a", "c") == 2
    np.testing.assert_array_equal(tax.label_codes(np.array(["c", "a", "zz"], dtype=object)), [2, 0, -1])


def test_unknown_taxonomy_name():
    with pytest.raises(LT3DError, match="unknown taxonomy 'nope'"):
        load_taxonomy("nope")


def test_derive_groups_thresholds():
    groups = derive_groups({"a": 60_000, "b": 50_000, "c": 5_000, "d": 4_999})
    assert groups == {"Many": ("a",), "Medium": ("b", "c"), "Few": ("d",)}
