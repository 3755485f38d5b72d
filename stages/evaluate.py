"""DVC stage `evaluate@<setting>-<flow>-<input>`: metrics/<setting>/<flow>/<input>/{ours,thesis}.json and step curves."""

import argparse
import csv
import json
from pathlib import Path

from pipeline.camera import Camera
from pipeline.cnn import load_checkpoint
from pipeline.config import load_params
from pipeline.deanimate import ESTIMATORS, Deanimator, inference_threads
from pipeline.errors import DataError
from pipeline.evaluation import evaluate
from pipeline.flow import load_spynet
from pipeline.scene import check_setting
from stages._cli import run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    for name in ("setting", "flow", "input"):
        parser.add_argument(f"--{name}", required=True)
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args()
    params = load_params(args.params)
    check_setting(args.setting)
    inference_threads(int(params["parallel"]["n_jobs"]))
    name = f"{args.setting}/{args.flow}/{args.input}"
    cnn, meta = load_checkpoint(Path("models") / name / "model.pt", args.setting, args.input)
    if meta["flow"] != args.flow:
        raise DataError(f"models/{name}/model.pt: checkpoint is for flow {meta['flow']!r}, not {args.flow!r}")
    sims = Path("data/sims") / args.setting / "test"
    from pipeline.dataset import load_info, sim_dirs
    first = sim_dirs(sims)
    if not first:
        raise DataError(f"{sims}: no test simulations")
    info = load_info(first[0])
    flow_metrics = Path("metrics/flow") / args.setting / f"{args.flow}.json"
    if not flow_metrics.is_file():
        raise DataError(f"{flow_metrics}: missing (run the flow stage)")
    flow_epe = json.loads(flow_metrics.read_text())["flow_epe"]
    spynet = load_spynet("models/spynet/model.pt") if args.flow == "spynet" else None
    camera = Camera.from_json(info["camera"])
    deanimators = {est: Deanimator(cnn, meta, params, camera, int(info["fps"]), args.flow, est, spynet)
                   for est in ESTIMATORS}
    results = evaluate(params, args.setting, deanimators, sims)
    out = Path("metrics") / name
    out.mkdir(parents=True, exist_ok=True)
    for est, (metrics, rows) in results.items():
        metrics["flow_epe"] = flow_epe
        (out / f"{est}.json").write_text(json.dumps(metrics, indent=2) + "\n")
        with open(out / f"{est}_steps.csv", "w", newline="") as fh:
            writer = csv.DictWriter(fh, fieldnames=list(rows[0]))
            writer.writeheader()
            writer.writerows(rows)
        print(est, json.dumps({k: metrics[k] for k in ("detection", "label_accuracy", "recon_mse", "inference_s")}))


if __name__ == "__main__":
    run(main)
