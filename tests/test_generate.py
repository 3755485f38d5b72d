"""The generate stage: determinism, the folder format and its reader, bad input."""

import hashlib
import json
from pathlib import Path

import numpy as np
import pandas as pd
import pytest

from pipeline.dataset import load_simulation, sim_dirs
from pipeline.errors import DataError
from stages.generate import generate_setting
from tests.conftest import run_stage, write_params


def tree_digest(root: Path) -> dict:
    return {str(p.relative_to(root)): hashlib.sha256(p.read_bytes()).hexdigest()
            for p in sorted(root.rglob("*")) if p.is_file()}


@pytest.fixture(scope="module")
def generated(tmp_path_factory, smoke_params):
    out = tmp_path_factory.mktemp("gen") / "friction"
    generate_setting({**smoke_params, "parallel": {"n_jobs": 2, "backend": "loky"}}, "friction", out, progress=False)
    return out


def test_byte_identical_for_any_worker_count(generated, smoke_params, tmp_path):
    one = tmp_path / "friction"
    generate_setting({**smoke_params, "parallel": {"n_jobs": 1, "backend": "loky"}}, "friction", one, progress=False)
    assert tree_digest(one) == tree_digest(generated)
    assert not list(tmp_path.glob("*.tmp"))


def test_byte_identical_on_a_dask_cluster(generated, smoke_params, tmp_path):
    """parallel.backend: dask without an address: a LocalCluster of n_jobs worker processes here."""
    out = tmp_path / "friction"
    generate_setting({**smoke_params, "parallel": {"n_jobs": 2, "backend": "dask", "address": None}}, "friction", out,
                     progress=False)
    assert tree_digest(out) == tree_digest(generated)


def kill_once(marker: Path, params: dict, setting: str, split: str, index: int, out: Path) -> None:
    """write_one, except that the first worker to run train/sim-00001 dies mid-task (SIGKILL, no cleanup)."""
    import os
    import signal

    from stages.generate import write_one

    if (split, index) == ("train", 1) and not marker.exists():
        marker.touch()
        os.kill(os.getpid(), signal.SIGKILL)
    write_one(params, setting, split, index, out)


def test_a_dask_worker_killed_mid_task_is_retried(generated, smoke_params, tmp_path):
    from pipeline.scene import SPLITS
    from stages.common import parallel_map

    out = tmp_path / "friction"
    for split in SPLITS:
        (out / split).mkdir(parents=True)
    jobs = [(tmp_path / "killed", smoke_params, "friction", split, i, out)
            for split in SPLITS for i in range(int(smoke_params["generate"]["sims"][split]))]
    list(parallel_map(kill_once, jobs, {"n_jobs": 2, "backend": "dask", "address": None}, "kill", progress=False))
    assert (tmp_path / "killed").exists()  # a worker did die
    assert tree_digest(out) == tree_digest(generated)


def test_an_unreachable_dask_scheduler_is_refused_in_seconds(smoke_params, tmp_path):
    import time

    params = {**smoke_params, "parallel": {"n_jobs": 2, "backend": "dask", "address": "tcp://127.0.0.1:9"}}
    began = time.monotonic()
    r = run_stage("generate", "--setting", "friction", "--out", str(tmp_path / "friction"),
                  "--params", str(write_params(tmp_path / "params.yaml", params)), cwd=tmp_path)
    assert r.returncode == 1 and time.monotonic() - began < 60
    assert r.stderr.strip().splitlines()[-1].startswith(
        "error: parallel.address: no Dask scheduler answers at tcp://127.0.0.1:9 within 10 s")
    assert not (tmp_path / "friction").exists() and not (tmp_path / "friction.tmp").exists()


def test_folder_format_and_reader(generated, smoke_params):
    sims = sim_dirs(generated / "train")
    assert len(sims) == smoke_params["generate"]["sims"]["train"]
    sim = load_simulation(sims[0])
    T = 60
    assert sim.frames.shape == (T, 128, 128, 3) and sim.frames.dtype == np.uint8
    assert sim.masks.shape == (T, 128, 128) and set(np.unique(sim.masks)) <= {0, 1, 2, 3}
    assert sim.states.shape == (3, T, 13)
    info = sim.info
    assert info["fps"] == 30 and info["num_balls"] == 3 and info["physics_hz"] == 240
    assert np.asarray(info["camera"]["K"]).shape == (3, 3) and len(info["camera"]["view_matrix"]) == 16
    assert set(info["0"]) >= {"label", "color", "radius", "mass", "rolling_friction", "lateral_friction",
                              "spinning_friction", "restitution"}
    # Spheres start on the floor with v_z = 0 and stay in the box (collisions with
    # walls and with spheres of other sizes can lift one by a few millimetres).
    radii = np.array([b.radius for b in sim.balls])
    np.testing.assert_allclose(sim.states[:, 0, 2], radii, atol=1e-6)
    assert np.all(sim.states[:, 0, 9] == 0)
    np.testing.assert_allclose(sim.states[:, :, 2], radii[:, None] + 0 * sim.states[:, :, 2], atol=0.02)
    assert np.all(np.abs(sim.states[:, :, :2]) < 0.5)
    csv = pd.read_csv(sims[0] / "ball-0.csv")
    assert list(csv.columns[:4]) == ["timestep", "pose_x", "pose_y", "pose_z"] and len(csv) == T


def test_seed_changes_data_and_splits_differ(generated):
    a = load_simulation(generated / "train" / "sim-00000", images=False).states
    b = load_simulation(generated / "test" / "sim-00000", images=False).states
    assert not np.allclose(a[:, 0], b[:, 0])


@pytest.fixture
def broken(generated, tmp_path):
    import shutil
    dst = tmp_path / "sim-00000"
    shutil.copytree(generated / "train" / "sim-00000", dst)
    return dst


@pytest.mark.parametrize("damage,expect", [
    (lambda d: (d / "timestep-5.png").unlink(), "timestep-5.png: missing"),
    (lambda d: (d / "mask-7.png").write_bytes(b"\x89PNG garbage"), "mask-7.png: corrupt"),
    (lambda d: (d / "ball-1.csv").write_text((d / "ball-1.csv").read_text().rsplit("\n", 3)[0] + "\n"), "ball-1.csv: 58 rows"),
    (lambda d: (d / "ball-2.csv").write_text((d / "ball-2.csv").read_text().replace("\n3,", "\n3,nan,", 1).replace(",nan,", ",nan,", 1)), "ball-2.csv"),
    (lambda d: (d / "info.json").write_text("{not json"), "info.json: corrupt JSON"),
    (lambda d: (d / "info.json").write_text(json.dumps({k: v for k, v in json.loads((d / "info.json").read_text()).items() if k != "1"})), "info.json: missing keys 1"),
])
def test_reader_names_the_bad_file(broken, damage, expect):
    damage(broken)
    with pytest.raises(DataError, match=expect.replace(".", r"\.")):
        load_simulation(broken)


def test_reader_size_mismatch(broken):
    import cv2
    cv2.imwrite(str(broken / "timestep-3.png"), np.zeros((64, 64, 3), np.uint8))
    with pytest.raises(DataError, match=r"timestep-3\.png: size"):
        load_simulation(broken)


def test_nan_in_csv(broken):
    path = broken / "ball-0.csv"
    table = pd.read_csv(path)
    table.loc[10, "vel_lin_x"] = np.nan
    table.to_csv(path, index=False)
    with pytest.raises(DataError, match=r"ball-0\.csv: NaN"):
        load_simulation(broken)


@pytest.mark.parametrize("edit,expect", [
    (("generate", "fps", 25), "generate.fps: 25 does not divide world.physics_hz=240"),
    (("generate", "num_balls", 0), "generate.num_balls: must be a positive int"),
    (("generate", "num_balls", 60), "generate.num_balls: 60 spheres"),
    (("camera", "width", -4), "camera.width: must be a positive int"),
    (("world", "physics_hz", 0), "world.physics_hz: must be a positive int"),
    (("generate", "duration_s", 1.01), "generate.duration_s"),
    (("generate", "initial_spin", "wobble"), "generate.initial_spin"),
    (("world", "restitution", 1.5), "world.restitution"),
])
def test_bad_params_fail_fast_with_one_line(params, tmp_path, edit, expect):
    section, key, value = edit
    params[section][key] = value
    write_params(tmp_path / "params.yaml", params)
    result = run_stage("generate", "--setting", "mass", cwd=tmp_path)
    assert result.returncode == 1
    assert result.stderr.strip().splitlines()[-1].startswith(f"error: {expect}"), result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "data").exists()


def test_unknown_setting(params, tmp_path):
    write_params(tmp_path / "params.yaml", params)
    result = run_stage("generate", "--setting", "colour", cwd=tmp_path)
    assert result.returncode == 1 and "error: setting: unknown setting 'colour'" in result.stderr
