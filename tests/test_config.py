"""params.yaml is exactly conf/ composed by Hydra with no overrides; profiles compose."""

import yaml

from tests.conftest import ROOT, composed


def test_params_yaml_is_the_composition_of_conf():
    assert yaml.safe_load((ROOT / "params.yaml").read_text()) == composed()


def test_profiles_compose():
    smoke, small, paper = (composed([f"profile={p}"]) for p in ("smoke", "small", "paper"))
    assert small == composed()
    assert paper["generate"]["sims"] == {"train": 1000, "val": 200, "test": 200}
    assert smoke["generate"]["sims"]["train"] < small["generate"]["sims"]["train"]
    assert composed(["grid.settings=[friction]"])["grid"]["settings"] == ["friction"]


def test_dvc_lock_holds_exactly_the_stages_of_dvc_yaml():
    """DVC keeps a stage's lock entry after the grid drops it; stale entries slow every stage
    (each run rewrites the whole file) and a missing one means committed results are incomplete."""
    from dvc.repo import Repo

    with Repo(str(ROOT)) as repo:
        defined = {stage.name for stage in repo.index.stages}
    locked = set(yaml.safe_load((ROOT / "dvc.lock").read_text())["stages"])
    assert sorted(locked - defined) == [] and sorted(defined - locked) == []
