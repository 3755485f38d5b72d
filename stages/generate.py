"""DVC stage `generate@<setting>`: PyBullet simulations -> data/sims/<setting>/<split>/sim-NNNNN/."""

import argparse
from pathlib import Path

from pipeline.config import load_params, validate_generate
from pipeline.generate import generate_setting
from pipeline.scene import check_setting
from stages._cli import run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--setting", required=True)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out", default=None, help="default: data/sims/<setting>")
    args = parser.parse_args()
    params = load_params(args.params)
    check_setting(args.setting)
    validate_generate(params)
    generate_setting(params, args.setting, Path(args.out or f"data/sims/{args.setting}"))


if __name__ == "__main__":
    run(main)
