"""The network inputs, the training augmentation and the networks' precision at test time."""

import copy

import cv2
import numpy as np
import pytest
import torch
from torch import nn

from pipeline.cnn import build_model
from pipeline.cnn_inputs import FLOW_SCALE, disc, flow_channels, proposal_input
from pipeline.errors import ConfigError
from pipeline.precision import bf16_missing, for_inference, inference_dtype
from pipeline.spynet import SpyNet, flow_pairs
from pipeline.training import dihedral
from tests.conftest import run_stage, write_params


def whole_image_input(frames, flows, circles, kind, crop, size):
    """The input by its definition: each plane masked over the whole crop (or frame), then resized."""
    h, w = frames[0].shape[:2]
    x0 = int(round(circles[:, 0].mean() - crop / 2)) if crop else 0
    y0 = int(round(circles[:, 1].mean() - crop / 2)) if crop else 0
    ch, cw = (crop, crop) if crop else (h, w)
    planes = ([(f, c, 255.0) for f, c in zip(frames, circles)] if kind != "flow" else []) + \
             ([(f, c, FLOW_SCALE) for f, c in zip(flows, circles[:-1])] if kind != "buffer" else [])
    out = []
    for image, (x, y, r), scale in planes:
        view = np.zeros((ch, cw, image.shape[2]), np.float32)
        sx0, sy0, sx1, sy1 = max(x0, 0), max(y0, 0), min(x0 + cw, w), min(y0 + ch, h)
        if sx1 > sx0 and sy1 > sy0:
            view[sy0 - y0:sy1 - y0, sx0 - x0:sx1 - x0] = image[sy0:sy1, sx0:sx1]
        masked = view / scale * disc((ch, cw), x - x0, y - y0, r)[..., None]
        if (ch, cw) != (size, size):
            masked = cv2.resize(masked, (size, size), interpolation=cv2.INTER_AREA).reshape(size, size, -1)
        out.append(masked)
    return np.concatenate(out, axis=-1).transpose(2, 0, 1)


@pytest.mark.parametrize("crop, size", [(128, 48), (0, 48), (96, 48), (48, 48), (40, 48), (100, 32)])
def test_an_input_built_under_its_discs_is_the_whole_image_one(crop, size):
    """Only the INTER_AREA blocks under each disc are resized: the same values, bit for bit, for crops
    that shrink by whole or fractional factors, that do not shrink, or that enlarge, and for discs
    cut by the image border or outside it."""
    rng = np.random.default_rng(crop + size)
    for h, w in ((256, 256), (200, 320)):
        frames = [rng.integers(0, 256, (h, w, 3), dtype=np.uint8) for _ in range(3)]
        flows = [rng.normal(scale=5.0, size=(h, w, 2)).astype(np.float32) for _ in range(2)]
        for _ in range(40):
            start = [rng.uniform(-20, w + 20), rng.uniform(-20, h + 20)]
            step = rng.normal(scale=6.0, size=2)
            circles = np.array([[*(start + k * step), 0.0] for k in range(3)])
            circles[:, 2] = rng.uniform(2.0, 30.0)
            for kind in ("buffer_flow", "flow", "buffer"):
                got = proposal_input(frames, flows, circles, kind, crop, size)
                want = whole_image_input(frames, flows, circles, kind, crop, size)
                assert got.dtype == np.float32 and got.shape == want.shape
                np.testing.assert_array_equal(got, want, err_msg=f"{kind} {circles.tolist()}")


def transform_scene(frames, flows, circles, element, size):
    """The scene itself under a symmetry of the square: pixels moved, flow vectors and centres turned with them."""
    frames, flows, circles = [f.copy() for f in frames], [f.copy() for f in flows], circles.copy()
    if element & 1:
        frames = [f.transpose(1, 0, 2) for f in frames]
        flows = [f.transpose(1, 0, 2)[..., ::-1] for f in flows]
        circles[:, [0, 1]] = circles[:, [1, 0]]
    if element & 2:
        frames, flows = [f[:, ::-1] for f in frames], [f[:, ::-1] * [-1, 1] for f in flows]
        circles[:, 0] = size - 1 - circles[:, 0]
    if element & 4:
        frames, flows = [f[::-1] for f in frames], [f[::-1] * [1, -1] for f in flows]
        circles[:, 1] = size - 1 - circles[:, 1]
    return ([np.ascontiguousarray(f) for f in frames], [np.ascontiguousarray(f, dtype=np.float32) for f in flows],
            circles)


@pytest.mark.parametrize("kind", ["buffer_flow", "flow"])
def test_dihedral_augmentation_is_the_input_of_the_turned_scene(kind):
    rng = np.random.default_rng(0)
    size, q = 64, 3
    frames = [rng.integers(0, 256, (size, size, 3), dtype=np.uint8) for _ in range(q)]
    flows = [rng.normal(size=(size, size, 2)).astype(np.float32) for _ in range(q - 1)]
    circles = np.array([[20.3, 31.0, 9.0], [23.1, 33.4, 9.0], [26.0, 35.2, 9.0]])
    x = torch.from_numpy(proposal_input(frames, flows, circles, kind, 0, 32))[None]
    for element in range(8):
        want = proposal_input(*transform_scene(frames, flows, circles, element, size), kind, 0, 32)
        got = dihedral(x, element, flow_channels(kind, q))[0].numpy()
        np.testing.assert_allclose(got, want, atol=1e-6, err_msg=f"element {element}")


THREADS_PROBE = """
import copy, torch
from pipeline.cnn import build_model, fuse_batch_norm
from pipeline.precision import classifier, for_inference
torch.manual_seed(0)
cnn = build_model(13, 6).eval()
model = classifier(cnn, "float32")
batched = for_inference(fuse_batch_norm(copy.deepcopy(cnn)), "float32", prepacked=True)
xs = [torch.rand(n, 13, 48, 48) for n in (1, 3, 8)]
outs = {}
for t in (1, 2):
    torch.set_num_threads(t)
    with torch.inference_mode():
        outs[t] = [model(x) for x in xs]
with torch.inference_mode():
    plain = [batched(x) for x in xs]
assert all(torch.equal(a, b) for a, b in zip(outs[1], outs[2])), "RowLinear: other bits on two threads"
assert all(torch.allclose(a, b, atol=1e-5) for a, b in zip(outs[2], plain)), "RowLinear: another layer"
"""


def test_the_cnns_probabilities_do_not_depend_on_the_thread_count():
    """Evaluate workers run the CNN on cpu.threads / n_jobs threads: with its last layer row by row (RowLinear)
    every batch gives the same bits on one thread as on two, under the stages' pins (a process of its own);
    MKL's product of the whole batch did not on the Zen 4 (probabilities ~3e-8 apart)."""
    import os
    import subprocess
    import sys

    from pipeline.cpu import environment

    env = {**os.environ, **environment({"isa": "avx2", "threads": 2})}
    result = subprocess.run([sys.executable, "-c", THREADS_PROBE], env=env, capture_output=True, text=True)
    assert result.returncode == 0, result.stderr[-2000:]


@pytest.mark.skipif(bf16_missing() is not None, reason="bfloat16 runs natively only with AVX512-BF16 or AMX")
def test_bfloat16_networks_match_float32():
    torch.manual_seed(0)
    model = build_model(13, 3).eval()
    x = torch.randn(4, 13, 48, 48)
    exact, half = for_inference(copy.deepcopy(model), "float32"), for_inference(copy.deepcopy(model), "bfloat16")
    with torch.inference_mode():
        p32, p16 = torch.softmax(exact(x), 1), torch.softmax(half(x), 1)
    assert p16.dtype == torch.float32 and (p16 - p32).abs().max() < 0.05
    packed = for_inference(copy.deepcopy(model), "bfloat16", prepacked=True)
    with torch.inference_mode():
        pp = torch.softmax(packed(x), 1)
    assert pp.dtype == torch.float32 and (pp - p32).abs().max() < 0.05
    with torch.inference_mode():  # prepacking is a bfloat16 layout: float32 stays as it is
        assert torch.equal(for_inference(copy.deepcopy(model), "float32", prepacked=True)(x), exact(x))
    # SpyNet through the flow API: float32 flows back, a bf16 rounding apart
    spynet = SpyNet(levels=4).eval()
    rng = np.random.default_rng(0)
    a, b = (rng.integers(0, 256, (2, 32, 32, 3), dtype=np.uint8) for _ in range(2))
    f32 = flow_pairs(for_inference(copy.deepcopy(spynet), "float32"), a, b)
    f16 = flow_pairs(for_inference(copy.deepcopy(spynet), "bfloat16"), a, b)
    assert f16.dtype == np.float32 and np.abs(f16 - f32).max() < 0.05 * max(1.0, np.abs(f32).max())


def test_bfloat16_only_where_native(monkeypatch):
    """The capability check forced off (no AVX512-BF16 or AMX, or oneDNN capped at AVX2) and on."""
    with pytest.raises(ConfigError, match="evaluate.precision: 'auto'"):
        inference_dtype("auto")  # float32 is scored; bfloat16 only when asked for
    assert inference_dtype("float32") == torch.float32
    for flag in ("_is_avx512_bf16_supported", "_is_amx_tile_supported"):
        monkeypatch.setattr(torch.cpu, flag, lambda: False)
    with pytest.raises(ConfigError, match="^evaluate.precision: bfloat16 needs native bf16 arithmetic, and this CPU "
                                          "has neither AVX512-BF16 nor AMX$"):
        inference_dtype("bfloat16")
    assert isinstance(for_inference(build_model(13, 3), "float32", prepacked=True), nn.Module)
    monkeypatch.setattr(torch.cpu, "_is_amx_tile_supported", lambda: True)
    monkeypatch.setenv("ONEDNN_MAX_CPU_ISA", "AVX2")
    with pytest.raises(ConfigError, match="oneDNN is capped at AVX2"):
        inference_dtype("bfloat16")
    monkeypatch.delenv("ONEDNN_MAX_CPU_ISA")
    assert inference_dtype("bfloat16") == torch.bfloat16


def test_evaluate_refuses_bfloat16_before_any_work(params, tmp_path):
    """Pinned to AVX2 (the default), bfloat16 cannot run on any CPU: one line, exit 1, nothing written."""
    params["evaluate"]["precision"] = "bfloat16"
    params["cpu"]["isa"] = "avx2"
    write_params(tmp_path / "params.yaml", params)
    result = run_stage("evaluate", "--setting", "mass", "--flow", "farneback", "--input", "buffer_flow", cwd=tmp_path)
    assert result.returncode == 1 and result.stderr.strip().splitlines() == [
        f"error: evaluate.precision: bfloat16 needs native bf16 arithmetic, and {bf16_missing_under_avx2()}"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["params.yaml"]


def bf16_missing_under_avx2() -> str:
    if not (torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported()):
        return "this CPU has neither AVX512-BF16 nor AMX"
    return "oneDNN is capped at AVX2 (cpu.isa: avx2 pins the arithmetic; cpu.isa: native lifts it)"
