"""Shared fixtures: params composed from conf/ (real Hydra), a repo copy for DVC runs."""

from __future__ import annotations

import copy
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml
from hydra import compose, initialize_config_dir
from omegaconf import OmegaConf

ROOT = Path(__file__).resolve().parents[1]
BIN = Path(sys.executable).parent


def composed(overrides=()) -> dict:
    with initialize_config_dir(config_dir=str(ROOT / "conf"), version_base=None):
        cfg = compose(config_name="config", overrides=list(overrides))
    return OmegaConf.to_container(cfg, resolve=True)


@pytest.fixture(scope="session")
def smoke_params() -> dict:
    return composed(["profile=smoke"])


@pytest.fixture
def params(smoke_params) -> dict:
    return copy.deepcopy(smoke_params)


def stage_env() -> dict:
    env = dict(os.environ)
    env["PATH"] = f"{BIN}{os.pathsep}{env.get('PATH', '')}"
    env["PYTHONPATH"] = str(ROOT)
    for key in ("GIT_AUTHOR_NAME", "GIT_COMMITTER_NAME"):  # `dvc exp run` commits; CI may have no identity
        env.setdefault(key, "pipeline tests")
    for key in ("GIT_AUTHOR_EMAIL", "GIT_COMMITTER_EMAIL"):
        env.setdefault(key, "tests@localhost")
    return env


def run_stage(stage: str, *args: str, cwd: Path) -> subprocess.CompletedProcess:
    """`python -m stages <stage> ...`, as DVC runs it."""
    return subprocess.run([sys.executable, "-m", "stages", stage, *args], cwd=cwd, env=stage_env(),
                          capture_output=True, text=True)


def write_params(path: Path, params: dict) -> Path:
    path.write_text(yaml.safe_dump(params, sort_keys=False))
    return path


def copy_repo(dest: Path) -> Path:
    """The project's source (tracked and untracked, not ignored) in a fresh git repo, without pipeline outputs."""
    files = subprocess.run(["git", "ls-files", "-co", "--exclude-standard"], cwd=ROOT, capture_output=True,
                           text=True, check=True).stdout.split()
    outputs = ("dvc.lock", "metrics/", "reports/", "dvclive/")  # what the pipeline writes: made afresh
    for rel in files:
        if rel.startswith(outputs):
            continue
        src = ROOT / rel
        if src.is_file():
            (dest / rel).parent.mkdir(parents=True, exist_ok=True)
            shutil.copy2(src, dest / rel)
    for cmd in (["git", "init", "-q"], ["git", "add", "-A"],
                ["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "copy"]):
        subprocess.run(cmd, cwd=dest, check=True, capture_output=True)
    return dest


def working_copy(repo: Path, dest: Path, cache: bool = True) -> Path:
    """A copy of a DVC repo (its workspace, git history and, with `cache`, DVC's cache, which `dvc status`
    and the run cache read) at `dest`: for a test that changes it, so that the session's smoke repo stays as
    the pipeline left it."""
    left = ["tmp"] if cache else ["tmp", "cache"]
    return Path(shutil.copytree(repo, dest, symlinks=True,
                                ignore=lambda folder, names: left if Path(folder).name == ".dvc" else []))


@pytest.fixture
def environ_kept():
    """os.environ as it was before the test, put back after it: for a test that runs code which sets this
    process's environment (a CPU pin, the workers' OpenMP policy), which the later tests' subprocesses inherit."""
    before = dict(os.environ)
    yield
    os.environ.clear()
    os.environ.update(before)


@pytest.fixture(scope="session")
def smoke_repo(tmp_path_factory) -> Path:
    """A copy of the project after `dvc exp run -S profile=smoke`: every stage's outputs, tiny."""
    root = copy_repo(tmp_path_factory.mktemp("repo"))
    result = subprocess.run(["dvc", "exp", "run", "-S", "profile=smoke"], cwd=root, env=stage_env(),
                            capture_output=True, text=True)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return root


@pytest.hookimpl(trylast=True)  # after -k and -m have deselected
def pytest_collection_modifyitems(config, items):
    """The emulated-CPU probe of tests/test_cpu.py runs for minutes on one core of two: start it now, beside
    the other tests, and check it last."""
    from tests import test_cpu

    emulated = [item for item in items if item.name == "test_pinned_arithmetic_is_the_same_on_an_avx2_only_cpu"]
    if emulated and shutil.which("valgrind"):
        config.stash[test_cpu.EMULATED] = test_cpu.start_emulated()
        items[:] = [item for item in items if item not in emulated] + emulated


def pytest_unconfigure(config):
    from tests import test_cpu

    running = config.stash.get(test_cpu.EMULATED, None)
    if running is not None and running.proc.poll() is None:  # the session ended before its check
        running.proc.kill()
        running.proc.wait()
