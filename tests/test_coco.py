"""COCO-style 2D detections in and out (ecosystem): pycocotools is the oracle for what we write, and
a hand-built mmdetection3d-style file for what we read.
"""

import json

import numpy as np
import pyarrow.parquet as pq

from lt3d.tables import read_parquet


def test_boxes2d_to_coco_loads_in_pycocotools_and_round_trips(small_tables, run_cli, tmp_path):
    from pycocotools.coco import COCO  # a dev dependency: always there in CI

    src = small_tables / "b2d.parquet"
    code, out, err = run_cli("convert", src, "-o", tmp_path / "dets.json", "--coco-kind", "dataset")
    assert code == 0, err
    table = read_parquet(src)
    coco = COCO(str(tmp_path / "dets.json"))  # pycocotools reads our file as a dataset
    assert len(coco.getAnnIds()) == len(table)
    names = {c["id"]: c["name"] for c in coco.loadCats(coco.getCatIds())}
    ann = coco.loadAnns([1])[0]
    image = coco.loadImgs([ann["image_id"]])[0]
    assert (image["sample_token"], image["camera"], names[ann["category_id"]]) == (
        table.data.column("sample_token")[0].as_py(),
        table.data.column("camera")[0].as_py(),
        table.data.column("label")[0].as_py(),
    )
    np.testing.assert_allclose(
        ann["bbox"],
        [
            table.col("x1")[0],
            table.col("y1")[0],
            table.col("x2")[0] - table.col("x1")[0],
            table.col("y2")[0] - table.col("y1")[0],
        ],
        rtol=1e-6,
    )
    # The detections list as a results file on the same images: pycocotools accepts it.
    results = coco.loadRes(json.loads((tmp_path / "dets.json").read_text())["annotations"])
    assert len(results.getAnnIds()) == len(table)
    code, _, err = run_cli("convert", tmp_path / "dets.json", "-o", tmp_path / "back.parquet")
    assert code == 0, err
    back = read_parquet(tmp_path / "back.parquet")
    for col in ("sample_token", "camera", "label"):
        assert back.data.column(col).to_pylist() == table.data.column(col).to_pylist()
    for col in ("score", "x1", "y1", "x2", "y2"):
        np.testing.assert_allclose(back.col(col), table.col(col), rtol=1e-6, atol=1e-3)


def _mmdet3d_mono_coco(tmp_path):
    """What mmdetection3d's nuScenes mono3d COCO file holds: images with the sample token and
    camera name, 0-based ids of the 10 nuScenes classes.
    """
    classes = [
        "car",
        "truck",
        "trailer",
        "bus",
        "construction_vehicle",
        "bicycle",
        "motorcycle",
        "pedestrian",
        "traffic_cone",
        "barrier",
    ]
    dataset = {
        "images": [
            {
                "id": 17,
                "file_name": "samples/CAM_FRONT/n015__CAM_FRONT__1.jpg",
                "token": "tok-a",
                "cam_name": "CAM_FRONT",
                "width": 1600,
                "height": 900,
            },
            {
                "id": 18,
                "file_name": "samples/CAM_BACK/n015__CAM_BACK__1.jpg",
                "token": "tok-a",
                "width": 1600,
                "height": 900,
            },
        ],  # no cam_name: the camera comes from the path
        "categories": [{"id": i, "name": c} for i, c in enumerate(classes)],
    }
    results = [
        {"image_id": 17, "category_id": 0, "bbox": [100.0, 200.0, 50.0, 40.0], "score": 0.9},
        {"image_id": 18, "category_id": 7, "bbox": [10.0, 20.0, 5.0, 30.0], "score": 0.4},
    ]
    (tmp_path / "mono.coco.json").write_text(json.dumps(dataset))
    (tmp_path / "results.json").write_text(json.dumps(results))
    return tmp_path / "results.json", tmp_path / "mono.coco.json"


def test_coco_results_with_the_mmdet3d_images_file(tmp_path, run_cli):
    results, images = _mmdet3d_mono_coco(tmp_path)
    code, _, err = run_cli(
        "convert", results, "--image-map", images, "--taxonomy", "nuscenes", "-o", tmp_path / "b2d.parquet"
    )
    assert code == 0, err
    data = pq.read_table(tmp_path / "b2d.parquet")
    # By hand: x2 = x + w, y2 = y + h; the second camera from the file name.
    assert data.column("sample_token").to_pylist() == ["tok-a", "tok-a"]
    assert data.column("camera").to_pylist() == ["CAM_FRONT", "CAM_BACK"]
    assert data.column("label").to_pylist() == ["car", "pedestrian"]
    np.testing.assert_allclose(
        np.stack([data.column(c).to_numpy() for c in ("x1", "y1", "x2", "y2")], 1),
        [[100, 200, 150, 240], [10, 20, 15, 50]],
    )


def test_coco_results_with_a_plain_image_map_and_the_errors(tmp_path, run_cli):
    results, _ = _mmdet3d_mono_coco(tmp_path)
    (tmp_path / "map.json").write_text(
        json.dumps({"17": ["tok-b", "CAM_FRONT_LEFT"], "18": {"sample_token": "tok-c", "camera": "CAM_BACK"}})
    )
    code, _, err = run_cli("convert", results, "--image-map", tmp_path / "map.json", "-o", tmp_path / "b.parquet")
    assert code == 0, err
    data = pq.read_table(tmp_path / "b.parquet")
    # No categories in a plain map: category ids index the taxonomy's classes (nuscenes-lt3d here).
    from lt3d.taxonomy import load_taxonomy

    classes = load_taxonomy("nuscenes-lt3d").classes
    assert data.column("label").to_pylist() == [classes[0], classes[7]]
    assert data.column("camera").to_pylist() == ["CAM_FRONT_LEFT", "CAM_BACK"]
    code, _, err = run_cli("convert", results, "-o", tmp_path / "c.parquet")
    assert code == 1 and "image id(s) 17, 18 have no sample token and camera (give --image-map" in err, err
    (tmp_path / "bad.json").write_text(json.dumps([{"image_id": 17, "bbox": [1, 2, 3, 4]}]))
    code, _, err = run_cli(
        "convert", tmp_path / "bad.json", "--image-map", tmp_path / "map.json", "-o", tmp_path / "d.parquet"
    )
    assert code == 1 and "detection 0 is not {image_id, category_id, bbox" in err, err
    code, _, err = run_cli(
        "convert", tmp_path / "b.parquet", "--image-map", tmp_path / "map.json", "-o", tmp_path / "e.json"
    )
    assert code == 1 and "--image-map applies to COCO input" in err
    assert not any((tmp_path / n).exists() for n in ("c.parquet", "d.parquet", "e.json"))


def test_convert_to_coco_writes_a_results_list_and_its_images(small_tables, run_cli, tmp_path):
    """A scored 2D table goes to COCO as the results list pycocotools' loadRes takes, its images
    and categories beside it; read back with --image-map it is the same table.
    """
    import contextlib
    import io

    from pycocotools.coco import COCO

    src = small_tables / "b2d.parquet"
    code, out, err = run_cli("convert", src, "-o", tmp_path / "res.json")
    assert code == 0 and "res.images.json" in out, err
    results = json.loads((tmp_path / "res.json").read_text())
    assert isinstance(results, list) and set(results[0]) == {"image_id", "category_id", "bbox", "score"}
    images = json.loads((tmp_path / "res.images.json").read_text())
    with contextlib.redirect_stdout(io.StringIO()):
        gt = COCO()
        gt.dataset = {**images, "annotations": []}
        gt.createIndex()
        loaded = gt.loadRes(str(tmp_path / "res.json"))
    assert len(loaded.getAnnIds()) == len(read_parquet(src))
    code, _, err = run_cli(
        "convert", tmp_path / "res.json", "--image-map", tmp_path / "res.images.json", "-o", tmp_path / "back.parquet"
    )
    assert code == 0, err
    back, table = read_parquet(tmp_path / "back.parquet"), read_parquet(src)
    assert back.data.column("sample_token").to_pylist() == table.data.column("sample_token").to_pylist()
    np.testing.assert_allclose(back.col("score"), table.col("score"), rtol=1e-6)
    # the images file is an output too: never replaced without --overwrite
    (tmp_path / "other.images.json").write_text("mine")
    code, _, err = run_cli("convert", src, "-o", tmp_path / "other.json")
    assert code == 1 and "--overwrite" in err and (tmp_path / "other.images.json").read_text() == "mine"
