"""SpyNet: exact warping, public-checkpoint loading, odd sizes, training that learns, determinism."""

import cv2
import numpy as np
import pytest
import torch

from pipeline.errors import DataError
from pipeline.flow import endpoint_errors
from pipeline.spynet import (SpyNet, backward_warp, flow_pairs, load_checkpoint, load_weights, save_checkpoint,
                             train_spynet)


def shifted_pairs(n: int, size: int, seed: int, max_shift: float = 3.0):
    """Smooth random textures and their copies translated by (u, v): img1[y, x] = img2[y + v, x + u]."""
    rng = np.random.default_rng(seed)
    pad = 8  # warp a larger texture and crop: no border in either image
    ones, twos, flows = [], [], []
    for _ in range(n):
        noise = rng.uniform(0, 1, (size + 2 * pad, size + 2 * pad, 3)).astype(np.float32)
        tex = cv2.GaussianBlur(noise, (0, 0), 6.0)  # smooth enough to survive the pyramid's pooling
        tex = np.clip((tex - tex.mean()) / tex.std() * 60 + 128, 0, 255).astype(np.uint8)
        u, v = rng.uniform(-max_shift, max_shift, 2)
        moved = cv2.warpAffine(tex, np.float32([[1, 0, u], [0, 1, v]]), tex.shape[1::-1], flags=cv2.INTER_LINEAR)
        ones.append(tex[pad:-pad, pad:-pad])
        twos.append(moved[pad:-pad, pad:-pad])
        flows.append(np.broadcast_to(np.float32([u, v]), (size, size, 2)))
    return np.stack(ones), np.stack(twos), np.stack(flows).astype(np.float32)


@pytest.fixture
def one_thread():
    """Tiny convs: thread sync costs more than it saves (2 threads ran 4-10x slower on a busy 2-core box)."""
    n = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(n)


def test_backward_warp_integer_shift_is_exact():
    image = torch.rand(2, 3, 20, 24, generator=torch.Generator().manual_seed(0))
    flow = torch.zeros(2, 2, 20, 24)
    flow[:, 0], flow[:, 1] = 2.0, -1.0  # sample at (x + 2, y - 1)
    warped = backward_warp(image, flow)
    # grid_sample's float32 coordinate arithmetic leaves ~1e-6 of rounding.
    torch.testing.assert_close(warped[:, :, 1:, :-2], image[:, :, :-1, 2:], rtol=0, atol=1e-5)


def test_warp_agrees_with_the_synthetic_ground_truth():
    ones, twos, flows = shifted_pairs(4, 48, seed=1)
    to_t = lambda a: torch.from_numpy(a).permute(0, 3, 1, 2).float()  # noqa: E731
    back = backward_warp(to_t(twos), to_t(flows))[:, :, 4:-4, 4:-4]
    good = (back - to_t(ones)[:, :, 4:-4, 4:-4]).abs().mean()
    bad = (backward_warp(to_t(twos), -to_t(flows)) - to_t(ones))[:, :, 4:-4, 4:-4].abs().mean()
    assert good < 0.2 * bad, (good, bad)  # grey levels; the residue is the two bilinear resamplings
    # The same convention as OpenCV's Farneback(prev=img1, next=img2).
    grey = [cv2.cvtColor(a, cv2.COLOR_RGB2GRAY) for a in (ones[0], twos[0])]
    fb = cv2.calcOpticalFlowFarneback(*grey, None, 0.5, 3, 15, 3, 5, 1.2, 0)
    assert endpoint_errors(fb[8:-8, 8:-8], flows[0, 8:-8, 8:-8]).mean() < 0.5


@pytest.mark.parametrize("old", [False, True])
def test_public_key_format_loads_and_gives_identical_flow(tmp_path, old):
    torch.manual_seed(0)
    src, dst = SpyNet(), SpyNet()
    state = src.state_dict()
    assert "netBasic.5.netBasic.8.weight" in state and "netBasic.0.netBasic.1.weight" not in state
    if old:
        state = {k.replace("net", "module"): v for k, v in state.items()}
    path = tmp_path / "network-test.pytorch"
    torch.save(state, path)
    load_weights(dst, path)
    one, two = torch.rand(1, 3, 64, 64), torch.rand(1, 3, 64, 64)
    with torch.no_grad():
        torch.testing.assert_close(dst(one, two), src(one, two), rtol=0, atol=0)


def test_bad_weight_files_raise_data_error_naming_the_file(tmp_path):
    model = SpyNet()
    state = model.state_dict()
    missing = tmp_path / "missing-key.pytorch"
    torch.save({k: v for k, v in state.items() if k != "netBasic.3.netBasic.4.bias"}, missing)
    shape = tmp_path / "wrong-shape.pytorch"
    torch.save({**state, "netBasic.0.netBasic.0.weight": torch.zeros(32, 6, 7, 7)}, shape)
    corrupt = tmp_path / "corrupt.pytorch"
    corrupt.write_bytes(np.random.default_rng(0).bytes(4096))
    for path in (missing, shape, corrupt, tmp_path / "absent.pytorch"):
        with pytest.raises(DataError, match=str(path)) as err:
            load_weights(model, path)
        assert "\n" not in str(err.value)
    with pytest.raises(DataError, match="levels"):  # the six-level public file into a five-level net
        torch.save(state, tmp_path / "six.pytorch")
        load_weights(SpyNet(levels=5), tmp_path / "six.pytorch")


def test_forward_keeps_odd_sizes():
    model = SpyNet().eval()
    with torch.no_grad():
        assert model(torch.rand(2, 3, 100, 70), torch.rand(2, 3, 100, 70)).shape == (2, 2, 100, 70)
    frames = np.zeros((3, 40, 52, 3), np.uint8)
    out = flow_pairs(model, frames, frames, batch_size=2)
    assert out.shape == (3, 40, 52, 2) and out.dtype == np.float32


@pytest.mark.parametrize("size", [(64, 64), (50, 70)])
def test_flow_inside_boxes_is_the_whole_frames_flow(size, one_thread):
    """Boxes at the image's edges and inside it, overlapping, one pixel, the whole image; sizes that
    are and are not a multiple of 2^(levels-1): inside every box the flow equals the whole frame's,
    bit for bit; outside, the finest level is skipped."""
    torch.manual_seed(0)
    model = SpyNet(levels=4).eval()
    h, w = size
    ones, twos, _ = shifted_pairs(2, max(size), seed=3)
    ones, twos = ones[:, :h, :w], twos[:, :h, :w]
    whole = flow_pairs(model, ones, twos)
    boxes = [(0, 9, 0, 12), (h - 7, h, w - 20, w), (20, 31, 25, 40), (24, 36, 30, 45), (30, 31, 5, 6)]
    for given in (boxes, [(0, h, 0, w)]):
        part = flow_pairs(model, ones, twos, boxes=given)
        for y0, y1, x0, x1 in given:
            np.testing.assert_array_equal(part[:, y0:y1, x0:x1], whole[:, y0:y1, x0:x1])
    assert not np.array_equal(flow_pairs(model, ones, twos, boxes=boxes), whole)
    nothing = flow_pairs(model, ones, twos, boxes=[])  # no proposals: the coarser levels' flow alone
    assert nothing.shape == whole.shape and np.isfinite(nothing).all()


def test_levels_below_the_first_run_are_a_zero_flow_and_the_checkpoint_keeps_it(tmp_path, one_thread):
    """A SpyNet run from level 2 gives, bit for bit, the flow of the same weights whose levels 0 and 1 put out a
    zero residual; it saves and loads with the level it runs from (an older checkpoint without it: every level)."""
    torch.manual_seed(1)
    model = SpyNet(levels=4).eval()
    ones, twos, _ = shifted_pairs(2, 48, seed=5)
    every = flow_pairs(model, ones, twos)
    zeroed = SpyNet(levels=4).eval()
    zeroed.load_state_dict(model.state_dict())
    with torch.no_grad():
        for k in (0, 1):
            last = list(zeroed.netBasic[k].netBasic)[-1]
            last.weight.zero_()
            last.bias.zero_()
    model.first = 2
    skipped = flow_pairs(model, ones, twos)
    np.testing.assert_array_equal(skipped, flow_pairs(zeroed, ones, twos))
    assert not np.array_equal(skipped, every)
    save_checkpoint(tmp_path / "model.pt", model, 0.25)
    loaded = load_checkpoint(tmp_path / "model.pt")
    assert loaded.first == 2
    np.testing.assert_array_equal(flow_pairs(loaded, ones, twos), skipped)
    ckpt = torch.load(tmp_path / "model.pt", weights_only=True)
    del ckpt["first"]
    torch.save(ckpt, tmp_path / "old.pt")
    np.testing.assert_array_equal(flow_pairs(load_checkpoint(tmp_path / "old.pt"), ones, twos), every)


def test_training_learns_translations(one_thread):
    """The training loop's wiring (pyramid targets, scales, sign, coarse to fine) on a tiny budget.

    Scored on the training pairs: generalising to new textures needs ~1000 pairs and ~600
    coarsest-level iterations (measured), too slow for a unit test.
    """
    ones, twos, flows = shifted_pairs(64, 64, seed=0)
    torch.manual_seed(0)
    model = SpyNet(levels=3)  # 16, 32, 64 px: shifts of up to 0.75 px at the coarsest level
    before = endpoint_errors(flow_pairs(model, ones, twos), flows).mean()
    zero = endpoint_errors(np.zeros_like(flows), flows).mean()
    # Level 0 is cheap and learns from scratch; the finer ones start from it (warm_start).
    alone = []
    history = train_spynet(model, ones, twos, flows, [300, 30, 10], batch_size=8, lr=3e-4, seed=0, progress=False,
                           passthrough=alone)
    after = endpoint_errors(flow_pairs(model, ones, twos), flows).mean()
    assert len(history) == len(alone) == 340 and np.isfinite(history).all()
    assert np.mean(history[270:300]) < 0.5 * np.mean(alone[270:300])  # level 0 beats the zero flow, its coarser
    assert after < 0.5 * zero and after < 0.5 * before, (zero, before, after)


def test_weighted_loss_and_endpoint_errors(one_thread):
    ones, twos, flows = shifted_pairs(8, 32, seed=2)
    weights = np.zeros(flows.shape[:3], np.float32)
    weights[:, 8:24, 8:24] = 4.0
    history = train_spynet(SpyNet(levels=2), ones, twos, flows, [2, 2], 4, 1e-3, 0, progress=False, weights=weights)
    assert len(history) == 4 and np.isfinite(history).all()
    # Uniform weights are the plain mean: the weighting normalises by the weight sum.
    runs = []
    for w in (None, np.full(flows.shape[:3], 3.0, np.float32)):
        torch.manual_seed(0)
        runs.append(train_spynet(SpyNet(levels=2), ones, twos, flows, [2, 2], 4, 1e-3, 0, progress=False, weights=w))
    np.testing.assert_allclose(runs[0], runs[1], rtol=1e-4)
    pred, gt = np.zeros((2, 3, 3, 2)), np.zeros((2, 3, 3, 2))
    pred[0, 0, 0] = [3.0, 4.0]
    mask = np.zeros((2, 3, 3), bool)
    mask[0, 0, :2] = True
    epe = endpoint_errors(pred, gt)
    assert epe.mean() == pytest.approx(5.0 / 18) and epe[mask].mean() == 2.5


def test_training_is_deterministic(one_thread):
    ones, twos, flows = shifted_pairs(8, 32, seed=3)
    states = []
    for _ in range(2):
        torch.manual_seed(123)  # same init for both; train_spynet's seed drives the rest
        model = SpyNet(levels=2)
        train_spynet(model, ones, twos, flows, [3, 3], batch_size=4, lr=1e-3, seed=7, progress=False)
        states.append(model.state_dict())
    for k in states[0]:
        assert torch.equal(states[0][k], states[1][k]), k
    torch.manual_seed(123)
    other = SpyNet(levels=2)
    train_spynet(other, ones, twos, flows, [3, 3], batch_size=4, lr=1e-3, seed=8, progress=False)
    assert not torch.equal(other.state_dict()["netBasic.1.netBasic.8.weight"], states[0]["netBasic.1.netBasic.8.weight"])


def test_the_cosine_schedule_starts_each_level_at_lr_and_decays_within_it(one_thread):
    """One iteration a level runs at lr alone (the decay restarts at every level), so it is the constant schedule
    bit for bit; with more iterations the later steps are smaller, and the cosine's weights end nearer the
    first step's than the constant's."""
    ones, twos, flows = shifted_pairs(8, 32, seed=4)

    def weights(iterations, schedule):
        torch.manual_seed(5)
        model = SpyNet(levels=2)
        train_spynet(model, ones, twos, flows, iterations, 4, 1e-3, 0, progress=False, schedule=schedule)
        return torch.cat([p.detach().flatten() for p in model.netBasic[1].parameters()])

    assert torch.equal(weights([1, 1], "cosine"), weights([1, 1], "constant"))
    first = weights([1, 1], "constant")
    moved = {s: (weights([1, 6], s) - first).norm() for s in ("constant", "cosine")}
    assert 0 < moved["cosine"] < moved["constant"], moved
    with pytest.raises(ValueError, match="schedule: expected one of constant, cosine, got 'step'"):
        train_spynet(SpyNet(levels=2), ones, twos, flows, [1, 1], 4, 1e-3, 0, progress=False, schedule="step")


def test_a_level_learned_only_where_its_loss_fell_a_tenth_below_the_coarser_flow_alone():
    from pipeline.spynet import learned_levels

    levels = [{"loss": 0.0016, "coarser_flow_alone": 0.0015},  # no better than the zero flow (the coarse levels here)
              {"loss": 0.064, "coarser_flow_alone": 0.139}, {"loss": 0.091, "coarser_flow_alone": 0.1},
              {"loss": None, "coarser_flow_alone": None}]  # 0 iterations
    assert learned_levels(levels) == [1]


def test_train_spynet_without_train_simulations_fails_in_one_line(tmp_path):
    from tests.conftest import ROOT, run_stage

    for setting in ("mass", "friction", "material", "mass_friction"):
        (tmp_path / "sims" / setting / "train").mkdir(parents=True)
    out = run_stage("train_spynet", "--params", str(ROOT / "params.yaml"), "--sims", str(tmp_path / "sims"),
                    "--out", str(tmp_path / "spynet"), cwd=tmp_path)
    assert out.returncode == 1 and out.stderr.strip().splitlines() == [
        f"error: {tmp_path / 'sims'}: no train simulations of grid.settings to train SpyNet on"]
    assert not (tmp_path / "spynet").exists()
