"""A small training and scoring through every math library the stages use, as digests of their results.

    python -m tests.cpu_probe avx2|native

Pins `cpu.isa` first (as `python -m stages` does), then runs numpy, OpenCV, PyBullet and torch (the
ResNet18 and SpyNet trained a few steps, then scored) on small seeded inputs and prints one JSON object:
what -> sha256 of the result's bytes. tests/test_cpu.py runs it on this CPU and on an emulated one.
"""

from __future__ import annotations

import hashlib
import json
import math
import sys

from pipeline.cpu import pin

pin({"isa": sys.argv[1], "threads": 2})

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from pipeline.camera import Camera  # noqa: E402
from pipeline.cnn import build_model, fuse_batch_norm  # noqa: E402
from pipeline.physics import Ball, World  # noqa: E402
from pipeline.spynet import SpyNet, flow_pairs, train_spynet  # noqa: E402
from pipeline.training import dihedral  # noqa: E402


def digest(*parts) -> str:
    h = hashlib.sha256()
    for x in parts:
        x = x.detach().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
        h.update(np.ascontiguousarray(x).tobytes())
    return h.hexdigest()[:16]


def main() -> None:
    rng = np.random.default_rng(0)
    out = {}
    x = rng.normal(size=(64, 48))
    out["numpy"] = digest(np.exp(x), np.log1p(np.abs(x)), np.sin(x), x @ x.T, x.sum(axis=0), np.linalg.norm(x, axis=1),
                          [math.erf(v) for v in x[0]])
    frames = rng.integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    g = [cv2.GaussianBlur(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), (5, 5), 1.5) for f in frames]
    fl = cv2.calcOpticalFlowFarneback(g[0], g[1], None, 0.5, 3, 15, 3, 5, 1.2, 0)
    out["opencv"] = digest(fl, cv2.resize(fl, (32, 32), interpolation=cv2.INTER_AREA),
                           cv2.resize(fl, (128, 128), interpolation=cv2.INTER_LINEAR),
                           cv2.distanceTransform((g[0] > 128).astype(np.uint8), cv2.DIST_L2, 5))
    world = {"box_size": 1.0, "wall_height": 0.2, "gravity": 9.81, "physics_hz": 240}
    balls = [Ball(0, (0.7, 0.3, 0.2), 0.07, 0.4, 0.01, 0.5, 0.001, 0.9),
             Ball(1, (0.3, 0.7, 0.5), 0.04, 0.2, 0.0001, 0.5, 0.001, 0.9)]
    with World(world, Camera(64, 64, 100.0), balls, 30, 16) as sim:
        sim.reset([[-0.2, 0.0, 0.07], [0.2, 0.01, 0.04]], [[2.0, 0.0, 0.0], [-1.5, 0.3, 0.0]])
        for _ in range(10):
            sim.step_frame()
        out["pybullet"] = digest(sim.state(), sim.render()[0])
    torch.manual_seed(0)
    cnn = build_model(13, 6)
    opt = torch.optim.SGD(cnn.parameters(), lr=0.01, momentum=0.9, weight_decay=1e-4)
    inputs, labels = torch.randn(4, 13, 32, 32), torch.tensor([0, 3, 5, 1])
    for element in (0, 5, 3):
        loss = torch.nn.functional.cross_entropy(cnn(dihedral(inputs, element, [(9, 10), (11, 12)])), labels)
        opt.zero_grad()
        loss.backward()
        opt.step()
    out["cnn_training"] = digest(torch.cat([p.detach().flatten() for p in cnn.parameters()]))
    with torch.inference_mode():
        out["cnn_scoring"] = digest(torch.softmax(fuse_batch_norm(cnn)(inputs).double(), 1))
    spynet = SpyNet(levels=3)
    ones, twos = (rng.integers(0, 256, (4, 32, 32, 3), dtype=np.uint8) for _ in range(2))
    train_spynet(spynet, ones, twos, rng.normal(size=(4, 32, 32, 2)).astype(np.float32), [2, 2, 2], 2, 3e-4, 0,
                 progress=False, crop=16)
    out["spynet_training"] = digest(torch.cat([p.detach().flatten() for p in spynet.parameters()]))
    out["spynet_scoring"] = digest(flow_pairs(spynet, ones, twos))
    print(json.dumps(out))


if __name__ == "__main__":
    main()
