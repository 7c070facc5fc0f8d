"""mmdetection3d ``results.pkl`` (what ``tools/test.py --out`` dumps) -> a Boxes3D table.

The file is a list with one dict per sample, in the infos' order: ``pts_bbox`` (mmdet3d v0.x) or
``pred_instances_3d`` (v1.x) holding LiDAR boxes (``boxes_3d``/``bboxes_3d``: an
``LiDARInstance3DBoxes`` whose ``tensor`` is (N, 7 or 9) ``x, y, z_bottom, l, w, h, yaw[, vx,
vy]`` in the LIDAR_TOP frame), ``scores_3d`` and ``labels_3d``. It is read with a restricted
unpickler and without mmdet3d: torch tensors (their storages loaded with
``torch.load(weights_only=True)``), numpy data, and mmdet3d's LiDAR box classes as plain records;
any other reference is refused. Sample tokens and poses come from the infos the model was run on
(``lt3d.data.mmdet3d_infos``): boxes go lidar -> global as the GT does, labels through the infos'
class ids. Camera boxes (``img_bbox``, ``CameraInstance3DBoxes``: one camera frame per image) are
refused: convert mmdet3d's nuScenes results JSON instead.
"""

from __future__ import annotations

import io
import pickle
from pathlib import Path
from typing import Any

import numpy as np

from lt3d.data.mmdet3d_infos import NUMPY_PICKLE_GLOBALS, info_classes, lidar_boxes_to_global, load_infos_document
from lt3d.errors import LT3DError
from lt3d.tables.schema import Frame, TableKind
from lt3d.tables.table import Table, table_from_columns
from lt3d.tables.validate import raise_if_problems, validate_arrow
from lt3d.taxonomy import load_taxonomy


class _Boxes:
    """Stands in for mmdet3d's box classes: the unpickled state (``tensor``, ``box_dim``, ...)."""

    kind = "lidar"


class _CameraBoxes(_Boxes):
    kind = "camera"


def _weights_only_storage(data: bytes) -> Any:
    import torch

    return torch.load(io.BytesIO(data), weights_only=True)


class _ResultsUnpickler(pickle.Unpickler):
    def find_class(self, module: str, name: str) -> Any:
        if module.startswith("mmdet3d.") and name.endswith("Instance3DBoxes"):
            return _CameraBoxes if name.startswith("Camera") else _Boxes
        if (module, name) == ("torch.storage", "_load_from_bytes"):
            return _weights_only_storage  # torch's own loader would unpickle the storage unrestricted
        if (module, name) in {
            ("torch._utils", "_rebuild_tensor_v2"),
            ("collections", "OrderedDict"),
            *NUMPY_PICKLE_GLOBALS,
        }:
            return super().find_class(module, name)
        raise pickle.UnpicklingError(
            f"refusing to load {module}.{name}: a results file holds boxes, scores and labels only"
        )


def _array(value: Any, where: str) -> np.ndarray:
    if isinstance(value, _Boxes):
        value = getattr(value, "tensor", None)
    if hasattr(value, "detach"):  # a torch tensor
        value = value.detach().cpu().numpy()
    try:
        return np.asarray(value, dtype=np.float64)
    except (TypeError, ValueError):
        raise LT3DError(f"{where}: not an array of numbers") from None


def read_mmdet3d_results(path: str | Path, infos: str | Path) -> Table:
    """Read a ``results.pkl`` with the infos it was computed on (see the module docstring).

    Raises:
        LT3DError: unreadable file, a reference the restricted unpickler refuses, camera boxes, a
            result count that differs from the infos' samples, or malformed entries.
    """
    path = Path(path)
    if not path.is_file():
        raise LT3DError(f"{path}: no such file")
    try:
        results = _ResultsUnpickler(io.BytesIO(path.read_bytes())).load()
    except (OSError, pickle.UnpicklingError, EOFError, ValueError, RuntimeError) as exc:
        raise LT3DError(f"{path}: not a readable mmdet3d results file ({exc})") from None
    if isinstance(results, dict) and "results" in results:
        results = results["results"]
    if not isinstance(results, list):
        raise LT3DError(f"{path}: an mmdet3d results file is a list of per-sample dicts")
    doc = load_infos_document(infos)
    data_list = doc["data_list"]
    classes = info_classes(doc)
    if len(results) != len(data_list):
        raise LT3DError(
            f"{path}: {len(results)} results but {infos} has {len(data_list)} samples (give the infos the "
            "model was run on)"
        )
    cols: dict[str, list[Any]] = {}
    tokens = []
    for i, (result, info) in enumerate(zip(results, data_list)):
        where = f"{path}: result {i}"
        entry = result.get("pred_instances_3d", result.get("pts_bbox")) if isinstance(result, dict) else None
        if entry is None and isinstance(result, dict) and "img_bbox" in result:
            raise LT3DError(
                f"{where}: camera boxes (img_bbox) are per camera frame; convert mmdet3d's nuScenes "
                "results JSON of this model instead"
            )
        if not isinstance(entry, dict):
            raise LT3DError(f"{where}: no 'pred_instances_3d' or 'pts_bbox' dict")
        boxes_obj = entry.get("bboxes_3d", entry.get("boxes_3d"))
        if isinstance(boxes_obj, _CameraBoxes):
            raise LT3DError(
                f"{where}: CameraInstance3DBoxes are per camera frame; convert mmdet3d's nuScenes results "
                "JSON of this model instead"
            )
        boxes = _array(boxes_obj, f"{where} boxes_3d")
        scores = _array(entry.get("scores_3d"), f"{where} scores_3d").reshape(-1)
        labels = _array(entry.get("labels_3d"), f"{where} labels_3d").reshape(-1).astype(np.int64)
        if boxes.ndim != 2 or boxes.shape[1] not in (7, 9) or not len(boxes) == len(scores) == len(labels):
            raise LT3DError(
                f"{where}: boxes_3d must be (N, 7 or 9) with N scores and labels, got {boxes.shape}, "
                f"{len(scores)}, {len(labels)}"
            )
        if ((labels < 0) | (labels >= len(classes))).any():
            raise LT3DError(
                f"{where}: label id {int(labels[(labels < 0) | (labels >= len(classes))][0])} outside the "
                f"infos' {len(classes)} classes"
            )
        token = info["token"]
        tokens.append(token)
        centre = boxes[:, :7].copy()
        centre[:, 2] += boxes[:, 5] / 2  # mmdet3d's LiDAR boxes stand on their bottom centre
        velocity = boxes[:, 7:9] if boxes.shape[1] == 9 else np.full((len(boxes), 2), np.nan)
        lidar2global = np.asarray(info["ego2global"], np.float64) @ np.asarray(
            info["lidar_points"]["lidar2ego"], np.float64
        )
        out: dict[str, Any] = lidar_boxes_to_global(centre, velocity, lidar2global)
        out.update(sample_token=[token] * len(boxes), label=[classes[k] for k in labels], score=scores)
        for key, values in out.items():
            cols.setdefault(key, []).extend(np.asarray(values).tolist())
    table = table_from_columns(
        {k: np.asarray(v, dtype=object if k in ("sample_token", "label") else None) for k, v in cols.items()},
        TableKind.BOXES3D,
        frame=Frame.GLOBAL,
        taxonomy="nuscenes",
        samples=tuple(tokens),
        provenance=({"tool": "convert", "from": "mmdet3d-results-pkl", "source": str(path), "infos": str(infos)},),
    )
    data, problems = validate_arrow(table.data, TableKind.BOXES3D, str(path), load_taxonomy("nuscenes"))
    raise_if_problems(problems, str(path))
    return table
