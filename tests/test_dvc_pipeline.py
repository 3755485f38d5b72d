"""`dvc exp run -S profile=smoke` in a temporary copy of the repo: real DVC, real Hydra, real stages."""

import subprocess

import pytest
import yaml

from pipeline.dataset import load_simulation, sim_dirs
from tests.conftest import composed, copy_repo, stage_env


def dvc(*args, cwd):
    result = subprocess.run(["dvc", *args], cwd=cwd, env=stage_env(), capture_output=True, text=True)
    assert result.returncode == 0, result.stdout + result.stderr
    return result.stdout


@pytest.fixture(scope="module")
def repo(tmp_path_factory):
    root = copy_repo(tmp_path_factory.mktemp("repo"))
    dvc("exp", "run", "-S", "profile=smoke", cwd=root)
    return root


def test_hydra_composes_the_profile_into_params(repo):
    assert yaml.safe_load((repo / "params.yaml").read_text()) == composed(["profile=smoke"])


def test_generate_outputs(repo):
    smoke = composed(["profile=smoke"])
    for setting in smoke["grid"]["settings"]:
        for split, n in smoke["generate"]["sims"].items():
            sims = sim_dirs(repo / "data" / "sims" / setting / split)
            assert len(sims) == n
        sim = load_simulation(sims[0])
        assert sim.info["setting"] == setting and sim.frames.shape[1:3] == (128, 128)


def test_second_repro_runs_nothing(repo):
    out = dvc("repro", cwd=repo)
    assert "Running stage" not in out
    assert "up to date" in dvc("status", cwd=repo).lower() or "Data and pipelines are up to date" in out
