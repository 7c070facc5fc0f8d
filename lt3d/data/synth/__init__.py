"""A synthetic long-tailed driving world written in the nuScenes format.

``generate(out, SynthConfig(...))`` writes tables, LIDAR_TOP keyframes and sweeps (ray-cast), six
camera JPEGs per keyframe and a train/val ``splits.json``; ``lt3d.data.nuscenes`` and the official
nuscenes-devkit both load it.
"""

from lt3d.data.synth.config import SynthConfig
from lt3d.data.synth.writer import generate

__all__ = ["SynthConfig", "generate"]
