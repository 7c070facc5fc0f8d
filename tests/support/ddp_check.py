"""Run by ``torchrun --nproc_per_node 2`` from ``test_detector_ddp.py``: the first DDP step's
gradients against one process on the union batch. Rank 0 writes the comparison as JSON.

In float64, so that the check is of the algorithm (synchronised batch norm, loss normalisation,
gradient averaging) and not of float32 summation order: in float32 the two differ by up to 1.5%
relative in a few backbone weights at initialisation (the forward passes agree to 1e-5), in
float64 by about 1e-12.
"""

import copy
import json
import sys

import torch

from lt3d.detectors.centerpoint import CenterPoint, centerpoint_presets
from lt3d.detectors.data.dataset import TrainingSet, collate
from lt3d.detectors.data.sources import NuScenesLidarSource
from lt3d.detectors.engine import distributed


def main(world: str, out: str) -> None:
    torch.set_num_threads(1)
    source = NuScenesLidarSource(world, "v1.0-mini", "train", 3)
    torch.manual_seed(0)
    model = CenterPoint(centerpoint_presets()["tiny"], source.taxonomy).double()
    data = TrainingSet(source, model.targets, model.grid, None, None, None, seed=0)
    items = [{k: (v.double() if v.is_floating_point() else v) for k, v in data[i].items()} for i in range(4)]

    # One process, the union batch, before any process group exists (plain batch norm).
    single = copy.deepcopy(model).train()
    union = collate(items)
    single.loss(single(union["points"], union["batch_index"], 4), union)["loss"].backward()
    reference = {name: p.grad.clone() for name, p in single.named_parameters() if p.grad is not None}

    ctx = distributed.setup("cpu")
    ddp = torch.nn.parallel.DistributedDataParallel(model.train())
    mine = collate(items[ctx.rank :: ctx.world_size])
    out_ = ddp(mine["points"], mine["batch_index"], mine["batch_size"])
    model.loss(out_, mine, distributed.count_mean(ctx))["loss"].backward()
    rel = {
        name: float((p.grad - reference[name]).abs().max() / reference[name].abs().max().clamp(min=1e-12))
        for name, p in model.named_parameters()
    }
    worst = max(rel, key=rel.get)
    if ctx.is_main:
        json.dump(
            {
                "world_size": ctx.world_size,
                "max_rel_diff": rel[worst],
                "worst": worst,
                "params": len(reference),
                "top": sorted(rel.items(), key=lambda kv: -kv[1])[:6],
            },
            open(out, "w"),
        )
    distributed.shutdown(ctx)


if __name__ == "__main__":
    main(sys.argv[1], sys.argv[2])
