"""Every DVC stage's entry point: `python -m stages <stage> [--params params.yaml] [options]`.

It pins the CPU arithmetic (params `cpu`, pipeline/cpu.py) before numpy, OpenCV or torch load, refuses a
params.yaml that is not a composition of conf/ (stages/compose.py), then runs stages/<stage>.py; bad input
ends it with one line, `error: ...`, and exit status 1.
"""

from __future__ import annotations

import importlib
import sys

from pipeline.config import load_params
from pipeline.cpu import pin
from stages.common import fail_in_one_line
from stages.compose import check as check_composition

STAGES = ("generate", "train_spynet", "flow", "proposals", "train", "evaluate", "report")


def main(argv: list[str]) -> None:
    if not argv or argv[0] not in STAGES:
        sys.exit(f"usage: python -m stages {{{','.join(STAGES)}}} [--params PARAMS] [options]")
    name, args = argv[0], argv[1:]
    sys.argv[0] = f"python -m stages {name}"  # argparse's program name

    def stage() -> None:
        path = args[args.index("--params") + 1] if "--params" in args[:-1] else "params.yaml"
        params = load_params(path)
        pin(params["cpu"])
        check_composition(path, params)  # a stale params.yaml: refused before any work
        importlib.import_module(f"stages.{name}").main(args)

    fail_in_one_line(stage)


if __name__ == "__main__":
    main(sys.argv[1:])
