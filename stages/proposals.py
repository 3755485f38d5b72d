"""DVC stage `proposals@<setting>-<method>`: data/proposals/<setting>/<method>/<split>.parquet + metrics."""

import argparse
import json
import os
import shutil
from pathlib import Path

from pipeline.config import load_params
from pipeline.proposals import proposals_split, score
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
    q, n_jobs = int(params["buffer"]["q"]), int(params["parallel"]["n_jobs"])
    out = Path("data/proposals") / args.setting / args.flow
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    tmp.mkdir(parents=True)
    metrics = {}
    for split in SPLITS:
        table, records = proposals_split(Path("data/sims") / args.setting / split,
                                         Path("data/flow") / args.setting / args.flow / split, q,
                                         params["world"], n_jobs)
        table.to_parquet(tmp / f"{split}.parquet", index=False)
        if split == "test":
            metrics = score(records)
    shutil.rmtree(out, ignore_errors=True)
    os.replace(tmp, out)
    path = Path("metrics/proposals") / args.setting / f"{args.flow}.json"
    path.parent.mkdir(parents=True, exist_ok=True)
    path.write_text(json.dumps(metrics, indent=2) + "\n")
    print(json.dumps(metrics))


if __name__ == "__main__":
    run(main)
