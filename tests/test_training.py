"""The training augmentation and the networks' precision at test time."""

import copy

import numpy as np
import pytest
import torch

from pipeline.cnn import build_model
from pipeline.cnn_inputs import flow_channels, proposal_input
from pipeline.errors import ConfigError
from pipeline.precision import for_inference
from pipeline.spynet import SpyNet, flow_pairs
from pipeline.training import dihedral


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


def test_bfloat16_networks_match_float32_and_precision_is_checked():
    torch.manual_seed(0)
    model = build_model(13, 3).eval()
    x = torch.randn(4, 13, 48, 48)
    exact, half = for_inference(copy.deepcopy(model), "float32"), for_inference(copy.deepcopy(model), "bfloat16")
    with torch.inference_mode():
        p32, p16 = torch.softmax(exact(x), 1), torch.softmax(half(x), 1)
    assert p16.dtype == torch.float32 and (p16 - p32).abs().max() < 0.05
    # SpyNet through the flow API: float32 flows back, a bf16 rounding apart
    spynet = SpyNet(levels=4).eval()
    rng = np.random.default_rng(0)
    a, b = (rng.integers(0, 256, (2, 32, 32, 3), dtype=np.uint8) for _ in range(2))
    f32 = flow_pairs(for_inference(copy.deepcopy(spynet), "float32"), a, b)
    f16 = flow_pairs(for_inference(copy.deepcopy(spynet), "bfloat16"), a, b)
    assert f16.dtype == np.float32 and np.abs(f16 - f32).max() < 0.05 * max(1.0, np.abs(f32).max())
    with pytest.raises(ConfigError, match="evaluate.precision"):
        for_inference(model, "float16")
