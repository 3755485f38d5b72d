"""Bad input, refused with one line naming the culprit (the file, or the dotted parameter) before any output.

The stages turn these errors into `error: <line>` and exit status 1 (stages/__main__.py; tests run a few
end to end); here each is raised where the defect is first read. Others live beside their subject:
corrupt and mis-sized PNGs, NaN and short CSVs (test_generate), checkpoints for another setting and
files that are not checkpoints (test_evaluation), placement (test_scene), an unreachable Dask scheduler
(test_generate), a user's frames and camera (test_footage). A params.yaml that conf/ no longer composes (a
stale composition) is refused by every stage (stages/compose.py), here through generate.
"""

from __future__ import annotations

import copy
import shutil

import numpy as np
import pandas as pd
import pytest

from pipeline.dataset import load_simulation
from pipeline.deanimate import PARTS, estimator_parts
from pipeline.errors import ConfigError, DataError
from pipeline.flow import load_flow, save_flow
from pipeline.windows import window_starts
from stages.evaluate import evaluate_split
from stages.train import read_proposals
from stages.compose import check as check_composition
from tests.conftest import ROOT, run_stage, write_params


def test_a_truncated_npz(tmp_path):
    path = tmp_path / "sim-00000.npz"
    flows = np.zeros((2, 8, 8, 2), np.float16)
    save_flow(path, np.array([0]), np.array([1, 2]), flows, flows[:0])
    assert load_flow(path)["forward"].shape == (2, 8, 8, 2)
    path.write_bytes(path.read_bytes()[: path.stat().st_size // 2])
    with pytest.raises(DataError, match=r"sim-00000\.npz: corrupt npz"):
        load_flow(path)


def test_a_missing_ball_csv(tmp_path, smoke_params):
    from stages.generate import write_one

    (tmp_path / "train").mkdir()
    write_one(smoke_params, "mass", "train", 0, tmp_path)
    folder = tmp_path / "train" / "sim-00000"
    (folder / "ball-1.csv").unlink()
    with pytest.raises(DataError, match=r"ball-1\.csv: missing"):
        load_simulation(folder)


def test_a_parquet_without_a_column(tmp_path):
    table = pd.DataFrame({"sim": [0], "window": [0], "frame": [1], "proposal": [0], "x": [1.0], "y": [2.0],
                          "r": [3.0], "gt_ball": [0], "detector": ["ours"]})
    table.drop(columns="gt_ball").to_parquet(tmp_path / "train.parquet")
    with pytest.raises(DataError, match=r"train\.parquet: missing columns gt_ball"):
        read_proposals(tmp_path / "train.parquet", "ours")


@pytest.mark.parametrize("key,value,message", [
    ("world.radii", [0.04, -0.07, 0.09], "world.radii: every value must be positive"),
    ("world.masses", [0.2, 0.0, 0.6], "world.masses: every value must be positive"),
    ("generate.num_balls", 40, "generate.num_balls: 40 spheres of radius up to 0.09"),
    ("camera.floor", "felt", "camera.floor: expected one of plain, checker, got 'felt'"),
])
def test_impossible_params_are_refused_by_the_generate_stage(smoke_params, tmp_path, key, value, message):
    params = copy.deepcopy(smoke_params)
    node = params
    *parents, leaf = key.split(".")
    for part in parents:
        node = node[part]
    node[leaf] = value
    r = run_stage("generate", "--setting", "mass", "--out", str(tmp_path / "mass"),
                  "--params", str(write_params(tmp_path / "params.yaml", params)), cwd=tmp_path)
    assert r.returncode == 1 and r.stderr.strip().splitlines()[-1].startswith(f"error: {message}"), r.stderr
    assert not list(tmp_path.glob("mass*"))


def test_an_unknown_spin_is_refused_before_any_work(smoke_params, tmp_path):
    params = copy.deepcopy(smoke_params)
    params["evaluate"]["spin"] = "sideways"
    r = run_stage("evaluate", "--setting", "mass", "--flow", "farneback", "--input", "buffer_flow", "--params",
                  str(write_params(tmp_path / "params.yaml", params)), cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert r.stderr.strip().splitlines()[-1] == "error: evaluate.spin: expected one of launch, rolling, got 'sideways'"


@pytest.mark.parametrize("key,value,message", [("schedule", "step", "expected one of constant, cosine, got 'step'"),
                                               ("skip_unlearned", "yes", "expected one of True, False, got 'yes'")])
def test_a_bad_spynet_training_setting_is_refused_before_any_work(params, tmp_path, key, value, message):
    params["flow"]["spynet"]["train"][key] = value
    r = run_stage("train_spynet", "--params", str(write_params(tmp_path / "params.yaml", params)),
                  "--sims", str(tmp_path / "no-sims"), "--out", str(tmp_path / "spynet"), cwd=tmp_path)
    assert r.returncode == 1, r.stderr
    assert r.stderr.strip().splitlines()[-1] == f"error: flow.spynet.train.{key}: {message}"
    assert not (tmp_path / "spynet").exists()


@pytest.mark.parametrize("part,value,message", [("detector", "hough", "expected one of ours, thesis, got 'hough'"),
                                                ("fit", "quadratic", "expected one of buffer, last, got 'quadratic'"),
                                                ("calibrate", "yes", "expected one of True, False, got 'yes'"),
                                                ("decision", "mean", "expected one of expected, map, got 'mean'"),
                                                ("labels", None, "expected one of evidence, cnn, got nothing")])
def test_every_part_of_ours_is_checked(smoke_params, part, value, message):
    evaluate = {**smoke_params["evaluate"], part: value}
    if value is None:
        del evaluate[part]
    with pytest.raises(ConfigError, match=f"^evaluate.{part}: {message}$"):
        estimator_parts("ours", evaluate)
    assert estimator_parts("thesis", evaluate) == {p: c[1] for p, c in PARTS.items()}  # the thesis's own


def test_unknown_setting(smoke_params, tmp_path):
    r = run_stage("generate", "--setting", "weight", "--params",
                  str(write_params(tmp_path / "params.yaml", smoke_params)), cwd=tmp_path)
    assert r.returncode == 1 and "error: setting: unknown setting 'weight'" in r.stderr


@pytest.mark.parametrize("q,future,frames,message", [
    (1, 20, 60, "buffer.q: needs at least 2 buffer frames"),
    (3, 0, 60, "buffer.future: needs at least 1 frame"),
    (3, 70, 60, "buffer.q: 3 buffer + 70 future frames do not fit in 60 frames"),
])
def test_a_buffer_or_horizon_the_clip_cannot_hold(q, future, frames, message):
    with pytest.raises(ConfigError, match=message.replace("+", r"\+")):
        window_starts(0, "mass", "test", 0, 4, frames, q, future)


def test_an_empty_split(smoke_params, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "data/sims/mass/test").mkdir(parents=True)
    with pytest.raises(DataError, match=r"data/sims/mass/test: no test simulations"):
        evaluate_split(smoke_params, "mass", "farneback", "buffer_flow", "test", progress=False)
    shutil.rmtree(tmp_path / "data")
    with pytest.raises(DataError, match=r"data/sims/mass/test: split folder is missing"):
        evaluate_split(smoke_params, "mass", "farneback", "buffer_flow", "test", progress=False)



@pytest.mark.parametrize("change,message", [
    (lambda p: p["evaluate"].pop("spin"), "lacks evaluate.spin"),  # composed before conf/ gained the key
    (lambda p: p["generate"].update(spin="zero"), "has generate.spin, which conf/ does not"),  # renamed since
])
def test_a_stale_params_yaml_is_refused(smoke_params, tmp_path, change, message):
    """params.yaml beside conf/ that conf/ no longer composes (`dvc repro` does not recompose it): every stage
    refuses it in one line before any work; new values for the same keys (what `dvc exp run -S` writes) run."""
    shutil.copytree(ROOT / "conf", tmp_path / "conf")
    params = copy.deepcopy(smoke_params)
    change(params)
    r = run_stage("generate", "--setting", "mass", "--out", str(tmp_path / "mass"),
                  "--params", str(write_params(tmp_path / "params.yaml", params)), cwd=tmp_path)
    line = r.stderr.strip().splitlines()[-1]
    assert r.returncode == 1 and line.startswith("error: ") and "params.yaml: stale" in line and message in line, r.stderr
    assert not list(tmp_path.glob("mass*"))
    (tmp_path / "other.yaml").write_text((tmp_path / "params.yaml").read_text())  # another file: the caller's
    assert check_composition(tmp_path / "other.yaml", params) is None
    check_composition(write_params(tmp_path / "params.yaml", smoke_params), smoke_params)  # the smoke profile
