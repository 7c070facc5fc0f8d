"""CenterPoint heads: LT3D's group-free head and the original multi-group head.

Both return ``heatmap`` (B, K, H, W) logits for the K classifier outputs (fine classes, then coarse
classes and ``object`` with the hierarchy) and ``box`` (B, G, 10, H, W) box codes per task group
(``lt3d.detectors.ops.coders.CENTER_CODE``); ``group_of`` maps each output to its group.
The group-free head has one group: one shared 3x3 conv, then one linear (1x1) classifier per
output and one set of regression branches shared by all classes.
"""

from __future__ import annotations

import math

import torch
from torch import nn

from lt3d.detectors.models.backbone import conv_bn_relu
from lt3d.detectors.models.init import init_bias

BRANCHES = (("reg", 2), ("height", 1), ("dim", 3), ("rot", 2), ("vel", 2))
HEATMAP_PRIOR = 0.1  # CenterPoint initialises the heatmap bias to -log((1 - p) / p) = -2.19


def _branch(c_in: int, c_out: int, convs: int) -> nn.Sequential:
    layers = [conv_bn_relu(c_in, c_in) for _ in range(convs)]
    return nn.Sequential(*layers, nn.Conv2d(c_in, c_out, 1))


class TaskHead(nn.Module):
    """One task: a shared 3x3 conv, heatmap logits for its outputs, the box branches and, with
    ``motion``, a moving/static logit (CenterPoint's ``velocity_gate_mps``).
    """

    def __init__(self, c_in: int, channels: int, num_outputs: int, branch_convs: int, motion: bool = False):
        super().__init__()
        self.shared = conv_bn_relu(c_in, channels)
        self.heatmap = _branch(channels, num_outputs, branch_convs)
        init_bias(self.heatmap[-1], -math.log((1 - HEATMAP_PRIOR) / HEATMAP_PRIOR))
        self.branches = nn.ModuleDict({name: _branch(channels, n, branch_convs) for name, n in BRANCHES})
        self.motion = _branch(channels, 1, branch_convs) if motion else None

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor | None]:
        x = self.shared(x)
        box = torch.cat([self.branches[name](x) for name, _ in BRANCHES], dim=1)  # (B, 10, H, W)
        return self.heatmap(x), box, (self.motion(x) if self.motion is not None else None)


class CenterHead(nn.Module):
    """A head over task groups of outputs.

    Args:
        c_in: input channels.
        channels: channels of each task's shared conv (512 at ``full`` for the group-free head).
        groups: output indices per task; ``[[0, ..., K-1]]`` is the group-free head.
        branch_convs: 3x3 convs in each branch before its 1x1 output (1 in CenterPoint; 0 keeps
            the CPU presets cheap).
        motion: also a moving/static logit per task, returned as ``motion`` (B, G, 1, H, W).
    """

    perm: torch.Tensor  # buffers, as mypy is to see them
    group_of: torch.Tensor

    def __init__(self, c_in: int, channels: int, groups: list[list[int]], branch_convs: int, motion: bool = False):
        super().__init__()
        self.groups = [list(g) for g in groups]
        self.num_outputs = sum(len(g) for g in groups)
        order = [i for g in self.groups for i in g]
        if sorted(order) != list(range(self.num_outputs)):
            raise ValueError(f"task groups must cover outputs 0..{self.num_outputs - 1} exactly once")
        self.register_buffer(
            "perm", torch.tensor(sorted(range(self.num_outputs), key=order.__getitem__)), persistent=False
        )
        group_of = torch.empty(self.num_outputs, dtype=torch.long)
        for g, members in enumerate(self.groups):
            group_of[members] = g
        self.register_buffer("group_of", group_of, persistent=False)
        self.tasks = nn.ModuleList(TaskHead(c_in, channels, len(g), branch_convs, motion) for g in self.groups)

    def forward(self, x: torch.Tensor) -> dict[str, torch.Tensor]:
        heatmaps, boxes, motions = zip(*(task(x) for task in self.tasks))
        heatmap = torch.cat(heatmaps, dim=1)[:, self.perm]  # back to output order
        out = {"heatmap": heatmap, "box": torch.stack(boxes, dim=1)}
        if motions[0] is not None:
            out["motion"] = torch.stack(motions, dim=1)
        return out
