"""Write params.yaml as DVC's Hydra composition of conf/ (what `dvc exp run` writes before running).

    python -m stages.compose                 # no overrides: the committed params.yaml
    python -m stages.compose profile=smoke   # e.g. for a local run of `dvc repro`
"""

import sys
from pathlib import Path

from dvc.utils.hydra import compose_and_dump


def main(overrides: list[str], output: str = "params.yaml") -> None:
    compose_and_dump(Path(output), str(Path("conf").resolve()), None, "config", Path.cwd(), overrides)


if __name__ == "__main__":
    main(sys.argv[1:])
