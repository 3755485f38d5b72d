"""Write params.yaml as DVC's Hydra composition of conf/ (what `dvc exp run` writes before running), and refuse a
params.yaml that is not one (`check`: every stage runs it first).

    python -m stages.compose                 # no overrides: the committed params.yaml
    python -m stages.compose profile=smoke   # e.g. for a local run of `dvc repro`
"""

import sys
from pathlib import Path

from pipeline.errors import ConfigError

PARAMS = "params.yaml"  # DVC's params file, what conf/ composes


def main(overrides: list[str], output: str = PARAMS) -> None:
    from dvc.utils.hydra import compose_and_dump

    compose_and_dump(Path(output), str(Path("conf").resolve()), None, "config", Path.cwd(), overrides)


def keys(tree: dict, prefix: str = "") -> set[str]:
    """Every dotted key of a nested mapping."""
    out = set()
    for k, v in tree.items():
        out.add(f"{prefix}{k}")
        if isinstance(v, dict):
            out |= keys(v, f"{prefix}{k}.")
    return out


def check(path: Path | str, params: dict) -> None:
    """A params.yaml beside a conf/ holds exactly the keys conf/ composes (overrides change values, never keys): one
    composed before conf/ gained, lost or renamed a key is stale, and a stage would run on what conf/ no longer says.
    (`dvc repro` does not recompose; `dvc exp run` does.) Other files (`--params other.yaml`) are the caller's."""
    path = Path(path)
    conf = path.parent / "conf"
    if path.name != PARAMS or not (conf / "config.yaml").is_file():
        return
    from hydra import compose, initialize_config_dir
    from omegaconf import OmegaConf

    with initialize_config_dir(config_dir=str(conf.resolve()), version_base=None):
        composed = OmegaConf.to_container(compose(config_name="config"), resolve=True)
    theirs, ours = keys(params), keys(composed)
    if theirs != ours:
        lacks, extra = sorted(ours - theirs), sorted(theirs - ours)
        said = "; ".join(part for part in (f"lacks {', '.join(lacks[:3])}" if lacks else "",
                                           f"has {', '.join(extra[:3])}, which conf/ does not" if extra else "") if part)
        raise ConfigError(f"{path}: stale, not a composition of conf/ ({said}); recompose it: "
                          "python -m stages.compose [overrides], or dvc exp run")


if __name__ == "__main__":
    main(sys.argv[1:])
