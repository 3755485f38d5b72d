"""A small training and scoring through every math library the stages use, as digests of their results.

    python -m tests.cpu_probe avx2|native [--small]

Pins `cpu.isa` first (as `python -m stages` does), then runs numpy, OpenCV, PyBullet and torch on seeded
inputs through the pipeline's own functions: the CNN trained by train_classifier and scored as evaluate
runs it, SpyNet trained by train_spynet and run as the flow stage (one thread) and evaluate (two threads)
run it. By default on the default profile's shapes (the ResNet18 on batches of 8 inputs of 13 x 48 x 48,
SpyNet's six levels on 64-px frames, eight pairs in the flow stage): about half an hour under valgrind.
`--small` keeps the networks' channels and levels at a quarter of the pixels (32-px CNN inputs, 32-px
SpyNet frames, two pairs): every kernel family of the default shapes (stage 4 of the ResNet and SpyNet's
coarsest levels below the kernel size, the strided convolutions' backward pass), in minutes there. Prints
one JSON object: what -> digest of the result's bytes. tests/test_cpu.py runs it on this CPU and on an
emulated one.
"""

from __future__ import annotations

import copy
import hashlib
import json
import math
import sys
from pathlib import Path

from pipeline.config import load_params
from pipeline.cpu import pin

PARAMS = load_params(Path(__file__).resolve().parents[1] / "params.yaml")
SMALL = "--small" in sys.argv[2:]
pin({**PARAMS["cpu"], "isa": sys.argv[1]})

import cv2  # noqa: E402
import numpy as np  # noqa: E402
import torch  # noqa: E402

from pipeline.camera import Camera  # noqa: E402
from pipeline.cnn import build_model, fuse_batch_norm  # noqa: E402
from pipeline.flow import spynet_flows  # noqa: E402
from pipeline.metrics import circle_iou  # noqa: E402
from pipeline.physics import Ball, World  # noqa: E402
from pipeline.precision import for_inference, rowwise_fc  # noqa: E402
from pipeline.spynet import SpyNet, train_spynet  # noqa: E402
from pipeline.training import train_classifier  # noqa: E402


def digest(*parts) -> str:
    h = hashlib.sha256()
    for x in parts:
        x = x.detach().numpy() if isinstance(x, torch.Tensor) else np.asarray(x)
        h.update(np.ascontiguousarray(x).tobytes())
    return h.hexdigest()[:16]


def libraries(rng: np.random.Generator) -> dict:
    x = rng.normal(size=(64, 48))
    frames = rng.integers(0, 256, (2, 64, 64, 3), dtype=np.uint8)
    g = [cv2.GaussianBlur(cv2.cvtColor(f, cv2.COLOR_RGB2GRAY), (5, 5), 1.5) for f in frames]
    fl = cv2.calcOpticalFlowFarneback(g[0], g[1], None, 0.5, 3, 15, 3, 5, 1.2, 0)
    world = {"box_size": 1.0, "wall_height": 0.2, "gravity": 9.81, "physics_hz": 240}
    balls = [Ball(0, (0.7, 0.3, 0.2), 0.07, 0.4, 0.01, 0.5, 0.001, 0.9),
             Ball(1, (0.3, 0.7, 0.5), 0.04, 0.2, 0.0001, 0.5, 0.001, 0.9)]
    with World(world, Camera.top_down(64, 64, 100.0), balls, 30, 16) as sim:
        sim.reset([[-0.2, 0.0, 0.07], [0.2, 0.01, 0.04]], [[2.0, 0.0, 0.0], [-1.5, 0.3, 0.0]])
        for _ in range(10):
            sim.step_frame()
        state, image = sim.state(), sim.render()[0]
    return {"numpy": digest(np.exp(x), np.log1p(np.abs(x)), np.sin(x), x @ x.T, x.sum(axis=0),
                            np.linalg.norm(x, axis=1), [math.erf(v) for v in x[0]],
                            circle_iou(np.abs(x[:, :3]), np.abs(x[:, 3:6]))),
            "opencv": digest(fl, cv2.resize(fl, (32, 32), interpolation=cv2.INTER_AREA),
                             cv2.resize(fl, (128, 128), interpolation=cv2.INTER_LINEAR),
                             cv2.distanceTransform((g[0] > 128).astype(np.uint8), cv2.DIST_L2, 5)),
            "pybullet": digest(state, image)}


def cnn(rng: np.random.Generator) -> dict:
    tr = {**PARAMS["train"], "iterations": 3, **({"batch_size": 4, "size": 32, "iterations": 2} if SMALL else {})}
    size, q, n = int(tr["size"]), int(PARAMS["buffer"]["q"]), 2 * int(tr["batch_size"])
    x = rng.normal(size=(n, 3 * q + 2 * (q - 1), size, size)).astype(np.float32)
    y = rng.integers(0, 6, n)
    model = train_classifier(x, y, x[:n // 2], y[:n // 2], 6, tr, 0, flows=[(9, 10), (11, 12)], progress=False)
    scoring = for_inference(rowwise_fc(fuse_batch_norm(copy.deepcopy(model))), "float32", prepacked=True)
    with torch.inference_mode():
        probs = torch.softmax(scoring(torch.from_numpy(x[:3])).double(), 1)
    # Stage 4's strided convolution on its default-profile input (3 x 3, a batch of 8): the gradient with
    # respect to its input came from a cache-blocked kernel before pipeline.conv.
    conv = build_model(13, 6).layer4[0].conv1
    x = torch.from_numpy(rng.normal(size=(8, 256, 3, 3)).astype(np.float32)).requires_grad_()
    conv(x).sum().backward()
    return {"cnn_training": digest(torch.cat([p.detach().flatten() for p in model.parameters()])),
            "cnn_scoring": digest(probs), "strided_gradient": digest(x.grad, conv.weight.grad)}


def spynet(rng: np.random.Generator) -> dict:
    sp = PARAMS["flow"]["spynet"]
    width = 128 if SMALL else int(PARAMS["camera"]["width"])
    side, batch, pairs = int(round(width * sp["scale"])), 2 if SMALL else 4, 2 if SMALL else 8
    model = SpyNet(levels=int(sp["levels"]))
    ones, twos = (rng.integers(0, 256, (batch, side, side, 3), dtype=np.uint8) for _ in range(2))
    truth = rng.normal(size=(batch, side, side, 2)).astype(np.float32)
    train_spynet(model, ones, twos, truth, [1] * (model.levels - 1) + [2], batch, 3e-4, 0, progress=False,
                 crop=side * 3 // 4)
    frames = rng.integers(0, 256, (pairs + 1, width, width), dtype=np.uint8)
    torch.set_num_threads(1)  # as the flow stage's workers run it
    stage = spynet_flows(model, frames[:-1], frames[1:], float(sp["scale"]))
    torch.set_num_threads(int(PARAMS["cpu"]["threads"]))  # as evaluate runs it
    scoring = for_inference(copy.deepcopy(model), "float32")
    # Ours in evaluate: the finest level only in boxes around its proposals (one at the frame's edge).
    boxes = [(width // 8, width // 3, width // 2, width * 3 // 4), (0, width // 5, width - width // 6, width)]
    whole, boxed = (spynet_flows(scoring, frames[:2], frames[1:3], float(sp["scale"]), boxes=b) for b in (None, boxes))
    return {"spynet_training": digest(torch.cat([p.detach().flatten() for p in model.parameters()])),
            "spynet_flow_stage": digest(stage), "spynet_scoring": digest(whole, boxed)}


def main() -> None:
    rng = np.random.default_rng(0)
    print(json.dumps({**libraries(rng), **cnn(rng), **spynet(rng)}))


if __name__ == "__main__":
    main()
