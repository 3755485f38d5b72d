"""Flow: windows, ground truth, Farnebäck against it, the npz format and its errors."""

import subprocess
import sys

import cv2
import numpy as np
import pytest
import yaml

from pipeline.errors import ConfigError, DataError
from pipeline.flow import FlowFile, farneback, ground_truth_flow, load_flow, save_flow, spynet_flows
from pipeline.spynet import SpyNet
from pipeline.windows import buffer_pairs, valid_starts, window_starts
from tests.conftest import composed


def test_windows_leave_room_for_the_future():
    starts = valid_starts(60, 3, 20)
    assert starts[0] == 0 and starts[-1] + 3 + 20 == 59
    drawn = window_starts(0, "mass", "test", 5, 4, 60, 3, 20)
    assert len(set(drawn)) == 4 and set(drawn) <= set(starts)
    assert np.array_equal(drawn, window_starts(0, "mass", "test", 5, 4, 60, 3, 20))
    assert not np.array_equal(drawn, window_starts(0, "mass", "test", 6, 4, 60, 3, 20))
    assert len(window_starts(0, "mass", "test", 5, 1000, 60, 3, 20)) == len(starts)  # capped
    assert list(buffer_pairs(np.array([0, 1]), 3)) == [1, 2, 3]
    with pytest.raises(ConfigError, match="buffer.q"):
        window_starts(0, "mass", "test", 0, 1, 20, 3, 20)


def disc_frame(x, y, r=12, size=96):
    img = np.full((size, size, 3), 255, np.uint8)
    yy, xx = np.mgrid[:size, :size]
    inside = (xx - x) ** 2 + (yy - y) ** 2 <= r * r
    shade = (120 + 60 * np.sin(xx / 3.0) * np.cos(yy / 4.0)).astype(np.uint8)  # texture for the flow
    img[inside] = np.stack([shade, shade // 2, shade // 3], -1)[inside]
    return img, inside.astype(np.uint8)


def test_ground_truth_flow_moves_sphere_pixels_with_the_centre():
    _, mask = disc_frame(40, 50)
    flow = ground_truth_flow(mask, np.array([[40.0, 50.0]]), np.array([[43.0, 48.5]]))
    assert np.allclose(flow[mask == 1], [3.0, -1.5]) and np.all(flow[mask == 0] == 0)


def test_farneback_recovers_a_translation(params):
    a, mask = disc_frame(40, 50)
    b, _ = disc_frame(42, 51)
    ga, gb = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (a, b))
    flow = farneback(ga, gb, params["flow"]["farneback"])
    gt = ground_truth_flow(mask, np.array([[40.0, 50.0]]), np.array([[42.0, 51.0]]))
    inner = cv2.erode(mask, np.ones((7, 7), np.uint8)) > 0
    assert np.linalg.norm(flow[inner] - gt[inner], axis=-1).mean() < 0.5


def test_spynet_at_reduced_scale_returns_full_size_flow():
    g = np.random.default_rng(0).integers(0, 255, (2, 64, 96), dtype=np.uint8)
    out = spynet_flows(SpyNet(levels=3), g, g, 0.5)
    assert out.shape == (2, 64, 96, 2) and out.dtype == np.float32


def test_npz_round_trip_and_errors(tmp_path):
    fwd = np.random.default_rng(0).normal(size=(3, 8, 8, 2)).astype(np.float32)
    path = tmp_path / "sim-00000.npz"
    save_flow(path, np.array([0, 1]), np.array([1, 2, 3]), fwd, -fwd)
    ff = FlowFile(path)
    assert list(ff.starts) == [0, 1]
    np.testing.assert_allclose(ff.forward(2), fwd[1], atol=1e-2)
    np.testing.assert_allclose(ff.backward(3), -fwd[2], atol=1e-2)
    with pytest.raises(DataError, match="no flow stored for frames 9 -> 10"):
        ff.forward(9)
    forward_only = tmp_path / "sim-00003.npz"  # a split outside flow.backward_splits
    save_flow(forward_only, np.array([0, 1]), np.array([1, 2, 3]), fwd, np.zeros((0, 8, 8, 2), np.float32))
    ff = FlowFile(forward_only)
    assert not ff.has_backward and ff.forward(1).shape == (8, 8, 2)
    with pytest.raises(DataError, match="sim-00003.npz: holds no backward flows"):
        ff.backward(1)
    with pytest.raises(DataError, match="sim-00009.npz: missing"):
        load_flow(tmp_path / "sim-00009.npz")
    bad = tmp_path / "sim-00001.npz"
    bad.write_bytes(b"PK\x03\x04 not a zip")
    with pytest.raises(DataError, match="sim-00001.npz: corrupt"):
        load_flow(bad)
    np.savez(tmp_path / "sim-00002.npz", starts=np.array([0]))
    with pytest.raises(DataError, match="missing arrays pairs"):
        load_flow(tmp_path / "sim-00002.npz")


def test_farneback_scale(params):
    """At scale 1 the plain OpenCV call; at 0.5 a displacement of most of a radius is still followed."""
    fp = params["flow"]["farneback"]
    a, mask = disc_frame(50, 60, r=20, size=128)
    b, _ = disc_frame(59, 53, r=20, size=128)
    ga, gb = (cv2.cvtColor(x, cv2.COLOR_RGB2GRAY) for x in (a, b))
    plain = cv2.calcOpticalFlowFarneback(ga, gb, None, fp["pyr_scale"], fp["levels"], fp["winsize"],
                                         fp["iterations"], fp["poly_n"], fp["poly_sigma"], fp["flags"])
    np.testing.assert_array_equal(farneback(ga, gb, {**fp, "scale": 1.0}), plain)
    half = farneback(ga, gb, {**fp, "scale": 0.5})
    assert half.shape == plain.shape and half.dtype == np.float32
    inner = cv2.erode(mask, np.ones((9, 9), np.uint8)) > 0
    gt = ground_truth_flow(mask, np.array([[50.0, 60.0]]), np.array([[59.0, 53.0]]))
    assert np.linalg.norm(half[inner] - gt[inner], axis=-1).mean() < 1.0


def test_flow_stage_refuses_a_scale_above_one(tmp_path):
    params = composed()
    params["flow"]["farneback"]["scale"] = 2.0
    path = tmp_path / "params.yaml"
    path.write_text(yaml.safe_dump(params))
    out = subprocess.run([sys.executable, "-m", "stages", "flow", "--setting", "mass", "--flow", "farneback",
                          "--params", str(path)], capture_output=True, text=True)
    assert out.returncode != 0 and "flow.farneback.scale" in out.stderr and len(out.stderr.strip().splitlines()) == 1


def test_flow_files_are_the_same_for_any_worker_count(params, tmp_path):
    """Workers compute and save whole simulations, SpyNet on one thread each: the same bytes for any n_jobs."""
    import torch

    from pipeline.scene import FLOW_SPLITS
    from stages.flow import flow_setting
    from stages.generate import generate_setting

    sims = tmp_path / "sims"
    generate_setting(params, "mass", sims, progress=False)
    torch.manual_seed(0)
    spynet = SpyNet(levels=int(params["flow"]["spynet"]["levels"])).eval()
    threads = torch.get_num_threads()
    try:
        # SpyNet first: loky restarts a worker whose memory grew 300 MB since its first job (torch's import)
        for method, model in (("spynet", spynet), ("farneback", None)):
            runs = []
            for n_jobs in (1, 2):
                params["parallel"]["n_jobs"] = n_jobs
                out = tmp_path / f"{method}-{n_jobs}"
                metrics = flow_setting(params, "mass", method, sims, out, model, progress=False)
                del metrics["ms_per_pair"]
                runs.append((metrics, {str(p.relative_to(out)): p.read_bytes() for p in sorted(out.rglob("*.npz"))}))
            assert runs[0] == runs[1]
            assert len(runs[0][1]) == sum(params["generate"]["sims"][split] for split in FLOW_SPLITS)
    finally:
        torch.set_num_threads(threads)
