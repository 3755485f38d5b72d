"""The buffer size: label accuracy and position error for each q, as DVC experiments: experiments/buffer_q.json.

Run after `make run` (its outputs are q = buffer.q, the baseline): `.venv/bin/python -m experiments.buffer_q
[--q 5 8] [--jobs 1] [--set profile=...]`. Each other q is one queued experiment of the evaluate stages it reads
(the friction and mass_friction cells, every flow) and what they need:

    dvc exp run --queue -n buffer-q5 -S buffer.q=5 evaluate@friction-farneback-buffer_flow ...
    dvc queue start -j 1

generate and SpyNet's training do not read buffer.q and come back from DVC's cache; those cells' flow,
proposals, train and evaluate stages run again (the other settings' do not: about half the grid's work). The
params stay the grid's: SpyNet trains on the grid's settings, so a narrower grid would change its flows as well
as q. Those cells' compare.json files (val and test, with their 95% intervals) are read from each experiment's
git ref; the report's "The buffer size" section prints them beside the baseline's.
"""

from __future__ import annotations

import argparse
import json
import subprocess
import time
from pathlib import Path

import yaml

from pipeline.atomic import write_text
from pipeline.cnn_inputs import MAIN_INPUT
from stages import paths

OUT = Path("experiments/buffer_q.json")
SETTINGS = ("friction", "mass_friction")  # where the label needs the motion, so the buffer's length matters
KEYS = ("label_accuracy", "position.1", "position.20", "velocity.1")


def run(*args: str) -> str:
    result = subprocess.run(args, capture_output=True, text=True)
    if result.returncode:
        raise SystemExit(f"error: {' '.join(args)}: {(result.stderr or result.stdout).strip().splitlines()[-1:]}")
    return result.stdout


def cells(read, flows: list[str]) -> dict:
    """{setting: {flow: {split: {key: {estimator: {value, ci}}}}}} from read(path) of each compare.json."""
    out = {}
    for setting in SETTINGS:
        for flow in flows:
            for split in ("val", "test"):
                c = read(paths.evaluation(setting, flow, MAIN_INPUT, "compare", split=split))
                out.setdefault(setting, {}).setdefault(flow, {})[split] = {
                    key: {est: c[key][est] for est in ("ours", "thesis")} for key in KEYS}
    return out


def stages(flows: list[str]) -> list[str]:
    """The evaluate stages whose compare.json files `cells` reads."""
    return [f"evaluate@{setting}-{flow}-{MAIN_INPUT}" for setting in SETTINGS for flow in flows]


def exp_ref(name: str) -> str:
    """The git ref DVC keeps an experiment's commit under (refs/exps/../<name>)."""
    refs = [r for r in run("git", "for-each-ref", "--format=%(refname)", "refs/exps").split() if r.endswith(f"/{name}")]
    if not refs:
        raise SystemExit(f"error: experiment {name}: no git ref (did it fail? `dvc queue logs {name}`)")
    return refs[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--q", type=int, nargs="+", default=[5, 8])
    parser.add_argument("--jobs", type=int, default=1, help="experiments at a time (`dvc queue start -j`)")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                        help="more overrides for every experiment, those the baseline ran with (e.g. profile=paper): "
                             "DVC composes conf/ with only the overrides given")
    args = parser.parse_args()
    params = yaml.safe_load(Path("params.yaml").read_text())
    base = int(params["buffer"]["q"])
    names = {q: f"buffer-q{q}" for q in args.q if q != base}
    for q, name in names.items():
        if name in run("dvc", "exp", "list", "--name-only").split():  # a rerun replaces it
            run("dvc", "exp", "remove", name)
        sets = [arg for kv in [*args.set, f"buffer.q={q}"] for arg in ("-S", kv)]
        run("dvc", "exp", "run", "--queue", "-n", name, *sets, *stages(params["grid"]["flows"]))
    run("dvc", "queue", "start", "-j", str(args.jobs))
    while any(s in run("dvc", "queue", "status") for s in ("Queued", "Running")):
        time.sleep(30)
    result = {"commit": run("git", "rev-parse", "--short", "HEAD").strip(), "settings": list(SETTINGS),
              "q": {str(base): cells(lambda p: json.loads(Path(p).read_text()), params["grid"]["flows"])}}
    for q, name in names.items():
        ref = exp_ref(name)
        ran = yaml.safe_load(run("git", "show", f"{ref}:params.yaml"))
        if {**ran, "buffer": {**ran["buffer"], "q": base}} != params:  # q alone may differ from the baseline
            raise SystemExit(f"error: experiment {name}: its params differ from params.yaml's in more than buffer.q "
                             "(pass the overrides the baseline ran with: --set KEY=VALUE)")
        result["q"][str(q)] = cells(lambda p: json.loads(run("git", "show", f"{ref}:{p}")), params["grid"]["flows"])
    write_text(OUT, json.dumps(result, indent=2) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
