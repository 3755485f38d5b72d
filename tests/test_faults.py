"""Runs that survive faults: a SIGKILL in the middle of any data stage's work, and two `dvc repro` at once.

Each stage writes its outputs whole (pipeline/atomic.py) and DVC removes a stage's outputs before running
it, so a killed stage leaves none of its outputs, only `.tmp` siblings; the next `dvc repro` runs it
again (or restores it from DVC's run cache) and gets the same bytes (the same DVC hashes) as the run
that was never interrupted.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import threading
import time
from pathlib import Path

import pytest
import yaml

from tests.conftest import stage_env, working_copy

STAGES = ["generate@friction", "flow@friction-farneback", "proposals@friction-farneback",
          "train@friction-farneback-buffer_flow", "evaluate@friction-farneback-buffer_flow"]
WORKING = re.compile(rb"\b[1-9]\d*/\d+ \[")  # a progress bar past its first item: the stage is mid-work


TIMED = re.compile(r'"(time_ms|inference_s|ms_per_pair)"')  # how long a stage took: the one thing a rerun changes


def untimed(node):
    """A metrics file without its timings."""
    if isinstance(node, dict):
        return {k: untimed(v) for k, v in node.items() if not TIMED.fullmatch(f'"{k}"')}
    return [untimed(v) for v in node] if isinstance(node, list) else node


@pytest.fixture(scope="module")
def repo(smoke_repo, tmp_path_factory):
    """A copy of the smoke repo, its DVC cache included, that these tests may damage."""
    return working_copy(smoke_repo, tmp_path_factory.mktemp("faults") / "repo")


def outs(repo, stage: str) -> dict:
    entry = yaml.safe_load((repo / "dvc.lock").read_text())["stages"][stage]
    return {o["path"]: o["md5"] for o in entry["outs"]}


def dvc(*args, cwd) -> subprocess.CompletedProcess:
    return subprocess.run(["dvc", *args], cwd=cwd, env=stage_env(), capture_output=True, text=True)


def start(*args, cwd) -> subprocess.Popen:
    return subprocess.Popen(["dvc", *args], cwd=cwd, env=stage_env(), stdout=subprocess.PIPE,
                            stderr=subprocess.STDOUT, start_new_session=True)


def kill_when_working(proc: subprocess.Popen, timeout: float = 300) -> bytes:
    """SIGKILL the process group once a progress bar shows work done; returns what it printed."""
    seen, working = bytearray(), threading.Event()

    def read():
        for chunk in iter(lambda: proc.stdout.read1(4096), b""):
            seen.extend(chunk)
            if WORKING.search(seen):
                working.set()
    reader = threading.Thread(target=read, daemon=True)
    reader.start()
    deadline = time.monotonic() + timeout
    while not working.wait(1) and reader.is_alive() and time.monotonic() < deadline:
        pass  # a stage that fails before its work ends the wait at once, not after the timeout
    try:
        os.killpg(proc.pid, signal.SIGKILL)  # the whole group: DVC, the stage and its workers
    except ProcessLookupError:  # all of it had exited already
        pass
    proc.wait()
    reader.join(5)
    assert working.is_set(), f"never got to work:\n{bytes(seen[-3000:]).decode(errors='replace')}"
    return bytes(seen)


@pytest.mark.parametrize("stage", STAGES)
def test_a_stage_killed_mid_work_leaves_nothing_taken_for_complete(repo, stage):
    def tmps():
        return {p.relative_to(repo) for p in repo.rglob("*.tmp") if ".dvc" not in p.parts}

    before, earlier = outs(repo, stage), tmps()
    files = {p: untimed(json.loads((repo / p).read_text())) if p.endswith(".json") and TIMED.search(
        (repo / p).read_text()) else None for p in before}
    try:
        kill_when_working(start("repro", "--force", "--single-item", stage, cwd=repo))
        for path in before:
            assert not (repo / path).exists(), f"{path} exists after {stage} was killed"
        # only `.tmp` siblings of outs, and what a killed writer left inside them
        siblings = {Path(f"{path}.tmp") for path in before}
        leftovers = {str(p) for p in tmps() - earlier if not siblings & {p, *p.parents}}
        assert not leftovers, leftovers
        status = dvc("status", stage, cwd=repo)
        assert status.returncode == 0 and "deleted" in status.stdout, status.stdout  # DVC knows it is not done
    finally:  # the next test starts from a complete repo even when this one failed
        result = dvc("repro", cwd=repo)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    after = outs(repo, stage)
    timed = {p for p in before if p in files and files[p] is not None}  # evaluate's metrics: times in them
    assert {p: h for p, h in after.items() if p not in timed} == {p: h for p, h in before.items() if p not in timed}
    for path in timed:
        assert untimed(json.loads((repo / path).read_text())) == files[path], path
    assert "up to date" in dvc("status", cwd=repo).stdout
    # (DVC may restore the stage from its run cache without running it: a `.tmp` then stays until it runs)


def test_two_repros_at_once_the_second_refuses(repo):
    stage = "generate@friction"
    before = outs(repo, stage)
    first = start("repro", "--force", "--single-item", stage, cwd=repo)
    time.sleep(0.5)
    deadline = time.monotonic() + 60
    while True:  # until the first holds DVC's lock
        second = dvc("repro", cwd=repo)
        if second.returncode or time.monotonic() > deadline:
            break
    first_out = first.communicate()[0].decode(errors="replace")
    assert first.returncode == 0, first_out[-3000:]
    assert second.returncode != 0 and "lock" in (second.stdout + second.stderr).lower(), second.stderr
    assert outs(repo, stage) == before
    assert "up to date" in dvc("status", cwd=repo).stdout
