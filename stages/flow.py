"""DVC stage `flow@<setting>-<method>`: data/flow/<setting>/<method>/<split>/sim-NNNNN.npz + EPE metrics."""

import argparse
import json
from pathlib import Path

from pipeline.config import load_params, positive
from pipeline.errors import ConfigError
from pipeline.flow import FLOW_METHODS, flow_setting, load_spynet
from pipeline.scene import SPLITS, check_setting
from stages._cli import run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--setting", required=True)
    parser.add_argument("--flow", required=True)
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args()
    params = load_params(args.params)
    check_setting(args.setting)
    if args.flow not in FLOW_METHODS:
        raise ConfigError(f"grid.flows: unknown flow method {args.flow!r}; expected one of {', '.join(FLOW_METHODS)}")
    splits = params["flow"]["backward_splits"]
    if not isinstance(splits, list) or "test" not in splits or not set(splits) <= set(SPLITS):
        raise ConfigError(f"flow.backward_splits: a list of splits that includes test (the thesis's estimator is "
                          f"scored there), got {splits!r}")
    scale = positive(params, f"flow.{args.flow}.scale")
    if scale > 1:
        raise ConfigError(f"flow.{args.flow}.scale: frames are resized down, so it must lie in (0, 1], got {scale}")
    model = load_spynet("models/spynet/model.pt") if args.flow == "spynet" else None
    metrics = flow_setting(params, args.setting, args.flow, Path("data/sims") / args.setting,
                           Path("data/flow") / args.setting / args.flow, model)
    out = Path("metrics/flow") / args.setting / f"{args.flow}.json"
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(metrics, indent=2) + "\n")
    print(json.dumps(metrics))


if __name__ == "__main__":
    run(main)
