"""dvc.yaml declares what each stage reads: every module of pipeline/ and stages/ it imports, every params key.

A module or key a stage reads but does not declare leaves its outputs "up to date" after an edit
that changes them: the stale result DVC exists to prevent. The imports are read from the modules'
own source (every import statement, at any depth, followed through pipeline/ and stages/); the
params keys by running each stage on the smoke data with a params file that holds only what its
dvc.yaml entry declares (and `parallel`, which by design changes no result): a read of any other
key stops the stage with `error: <key>: missing from params`.
"""

from __future__ import annotations

import ast
import re
import subprocess
from concurrent.futures import ThreadPoolExecutor
from pathlib import Path

import pytest
import yaml

from tests.conftest import ROOT, stage_env, working_copy

UNDECLARED_PARAMS = ("parallel",)  # worker counts and backends: the same bits for any value (tests keep that)


def stages() -> dict:
    return yaml.safe_load((ROOT / "dvc.yaml").read_text())["stages"]


def entry_modules(cmd: str) -> list[str]:
    """The modules a stage's command runs: `python -m stages <name>` runs stages/__main__.py, then stages/<name>.py."""
    found = re.search(r"python -m stages(?:\.(\w+)|\s+(\w+))", cmd)
    assert found, f"stage command {cmd!r} does not run `python -m stages <name>`"
    return [f"stages.{found.group(1)}"] if found.group(1) else ["stages.__main__", f"stages.{found.group(2)}"]


def module_file(name: str) -> Path | None:
    """The file of a module of this project (a package's __init__.py), None outside pipeline/ and stages/."""
    if name.split(".")[0] not in ("pipeline", "stages"):
        return None
    path = ROOT.joinpath(*name.split("."))
    for candidate in (path.with_suffix(".py"), path / "__init__.py"):
        if candidate.is_file():
            return candidate
    return None


def imported(path: Path) -> set[str]:
    """Every module an import statement anywhere in the file names (with its parent packages)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            found = [alias.name for alias in node.names]
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            found = [node.module] + [f"{node.module}.{alias.name}" for alias in node.names]
        else:
            continue
        for name in found:
            parts = name.split(".")
            names.update(".".join(parts[:k]) for k in range(1, len(parts) + 1))
    return names


def closure(modules: list[str]) -> set[str]:
    """The project files the modules import, directly or through the project's other modules (themselves and
    their packages included)."""
    seen, todo = set(), ["stages", *modules]
    while todo:
        path = module_file(todo.pop())
        if path is None or path in seen:
            continue
        seen.add(path)
        todo += sorted(imported(path))
    return {p.relative_to(ROOT).as_posix() for p in seen}


@pytest.mark.parametrize("name", sorted(stages()))
def test_every_imported_module_is_a_declared_dep(name):
    stage = stages()[name]
    want = closure(entry_modules(stage["cmd"]))
    declared = {d for d in stage.get("deps", []) if d.endswith(".py")}
    assert not want - declared, f"stage {name} imports {sorted(want - declared)}, which dvc.yaml does not declare"
    assert not declared - want, f"stage {name} declares {sorted(declared - want)}, which it does not import"


def restricted(params: dict, declared: list[str]) -> dict:
    """params with only the declared dotted keys (and the exempt ones)."""
    out: dict = {}
    for key in [*declared, *UNDECLARED_PARAMS]:
        node, into, parts = params, out, key.split(".")
        for part in parts[:-1]:
            node = node[part]
            into = into.setdefault(part, {})
        into[parts[-1]] = node[parts[-1]]
    return out


def resolved(repo: Path) -> dict:
    """Each stage item DVC runs in the smoke repo: name -> (command, declared params, deps, outs), from dvc.lock."""
    lock = yaml.safe_load((repo / "dvc.lock").read_text())["stages"]
    return {name: (entry["cmd"], sorted(entry.get("params", {}).get("params.yaml", {})),
                   [d["path"] for d in entry.get("deps", [])], [o["path"] for o in entry.get("outs", [])])
            for name, entry in lock.items()}


def waves(items: dict) -> list[list[str]]:
    """The items ({name: (deps, outs)}) in rounds: none reads what another in its round writes (DVC keeps
    outputs apart), and each runs after the items whose outputs it reads."""
    def overlap(a, b):  # one path is the other or holds it
        return a == b or a.startswith(b.rstrip("/") + "/") or b.startswith(a.rstrip("/") + "/")

    left, rounds = dict(items), []
    while left:
        ready = sorted(n for n, (deps, _) in left.items()
                       if not any(overlap(d, o) for m, (_, outs) in left.items() if m != n for d in deps for o in outs))
        assert ready, f"a cycle among {sorted(left)}"
        rounds.append(ready)
        for n in ready:
            del left[n]
    return rounds


def test_every_params_key_a_stage_reads_is_declared(smoke_repo, tmp_path):
    """Run one item of each stage (each flow method where the params differ by it) on the smoke outputs
    with only its declared params: it must finish. Items that do not read each other's outputs run two at a
    time (most of a stage item's time on smoke is importing torch and starting workers)."""
    repo = working_copy(smoke_repo, tmp_path / "repo", cache=False)
    params = yaml.safe_load((repo / "params.yaml").read_text())
    items = resolved(repo)
    chosen = {}  # one item of each stage for each flow method: their code paths and params differ by it
    for name in sorted(items):
        flow = next((f for f in ("farneback", "spynet") if f in name.split("@")[-1].split("-")), None)
        chosen.setdefault((name.split("@")[0], flow), name)

    def run(name):
        cmd, declared = items[name][:2]
        path = repo / f"params-{name.replace('@', '-')}.yaml"
        path.write_text(yaml.safe_dump(restricted(params, declared), sort_keys=False))
        result = subprocess.run([*cmd.split(), "--params", path.name], cwd=repo, env=stage_env(),
                                capture_output=True, text=True)
        lines = [line for line in result.stderr.splitlines() if line.strip()]
        return f"{name}: {lines[-1] if lines else result.returncode}" if result.returncode else None

    failures = []
    with ThreadPoolExecutor(2) as pool:
        for names in waves({n: items[n][2:] for n in chosen.values()}):
            failures += [f for f in pool.map(run, names) if f]
    assert not failures, "stages read params that dvc.yaml does not declare:\n" + "\n".join(failures)


def test_the_rounds_keep_each_item_after_what_it_reads():
    rounds = waves({"a": ([], ["data/a"]), "b": (["data/a/x"], ["data/b"]), "c": (["data/a"], ["data/c"]),
                    "d": (["data/b", "data/c"], ["out"]), "e": (["data/ab"], ["data/e"]), "f": (["data"], ["report"])})
    assert rounds == [["a", "e"], ["b", "c"], ["d", "f"]]
