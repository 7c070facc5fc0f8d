"""One worker of a fake torchrun attempt: rank 0 waits ``argv[1]`` seconds before it joins, so the
other rank looks up its address first; then the group all-reduces a one and prints the sum.
"""

import os
import sys
import time

import torch
import torch.distributed as dist

from lt3d.detectors.engine.distributed import setup, shutdown

if os.environ["RANK"] == "0":
    time.sleep(float(sys.argv[1]))
ctx = setup("cpu")
t = torch.ones(1)
dist.all_reduce(t)
print(f"sum {t.item():.0f}", flush=True)
shutdown(ctx)
