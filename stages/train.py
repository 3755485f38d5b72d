"""DVC stage `train@<setting>-<flow>-<input>`: models/<setting>/<flow>/<input>/model.pt + DVCLive logs."""

import argparse
import json
from pathlib import Path

import torch
from dvclive import Live

from pipeline.cnn import save_checkpoint
from pipeline.cnn_inputs import flow_channels, parse_input
from pipeline.config import load_params
from pipeline.errors import ConfigError
from pipeline.scene import check_setting, label_table
from pipeline.training import build_dataset, evaluate_accuracy, train_classifier
from stages._cli import run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--setting", required=True)
    parser.add_argument("--flow", required=True)
    parser.add_argument("--input", required=True)
    parser.add_argument("--params", default="params.yaml")
    args = parser.parse_args()
    params = load_params(args.params)
    check_setting(args.setting)
    kind, full_frame = parse_input(args.input)
    tr = dict(params["train"], crop=0) if full_frame else params["train"]
    for key in ("epochs", "iterations", "batch_size", "size"):
        if int(tr[key]) <= 0:
            raise ConfigError(f"train.{key}: must be positive, got {tr[key]}")
    torch.set_num_threads(int(params["parallel"]["n_jobs"]))
    x, y = build_dataset(args.setting, args.flow, "train", params, kind, tr)
    xv, yv = build_dataset(args.setting, args.flow, "val", params, kind, tr)
    labels = label_table(args.setting, params["world"])
    name = f"{args.setting}/{args.flow}/{args.input}"
    with Live(dir=f"dvclive/{name}", dvcyaml=None, save_dvc_exp=False, report=None) as live:
        model = train_classifier(x, y, xv, yv, len(labels), tr, int(params["seed"]), live=live,
                                 flows=flow_channels(kind, int(params["buffer"]["q"])))
        _, val_acc = evaluate_accuracy(model, xv, yv)
        live.summary["val_accuracy"] = val_acc
        live.summary["train_samples"] = len(x)
    out = Path("models") / name
    out.mkdir(parents=True, exist_ok=True)
    save_checkpoint(out / "model.pt", model, {
        "setting": args.setting, "flow": args.flow, "input": args.input, "kind": kind, "q": int(params["buffer"]["q"]),
        "channels": int(x.shape[1]), "crop": int(tr["crop"]), "size": int(tr["size"]), "labels": labels,
    })
    print(json.dumps({"model": str(out / "model.pt"), "train_samples": len(x), "val_accuracy": val_acc}))


if __name__ == "__main__":
    run(main)
