"""DVC stage `generate@<setting>`: PyBullet simulations -> data/sims/<setting>/<split>/sim-NNNNN/."""

from __future__ import annotations

from pathlib import Path

from pipeline.atomic import atomic_dir
from pipeline.config import validate_generate
from pipeline.dataset import sim_name, write_simulation
from pipeline.generate import simulate
from pipeline.scene import SPLITS, check_placement, check_setting
from stages import paths
from stages.common import parallel_map, stage_args


def write_one(params: dict, setting: str, split: str, index: int, out: Path) -> None:
    info, states, frames, masks = simulate(params, setting, split, index)
    write_simulation(out / split / sim_name(index), info, states, frames, masks)


def generate_setting(params: dict, setting: str, out: Path | str, progress: bool = True) -> None:
    """All splits of one setting into `out`, published whole; each simulation from its own seed, on any worker."""
    check_setting(setting)
    check_placement(setting, params["world"], int(params["generate"]["num_balls"]))
    jobs = [(split, i) for split in SPLITS for i in range(int(params["generate"]["sims"][split]))]
    with atomic_dir(out) as tmp:
        for split in SPLITS:
            (tmp / split).mkdir()
        for _ in parallel_map(write_one, [(params, setting, split, i, tmp) for split, i in jobs], params["parallel"],
                              f"generate {setting}", progress):
            pass


def main(argv: list[str]) -> None:
    args, params = stage_args(__doc__, argv, "setting", out=None)
    check_setting(args.setting)
    validate_generate(params)
    generate_setting(params, args.setting, Path(args.out) if args.out else paths.sims(args.setting))
