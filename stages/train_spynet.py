"""DVC stage `train_spynet`: models/spynet/model.pt for the flow stage.

With flow.spynet.weights set (a path or URL of a public sniklaus-format checkpoint)
the stage loads those weights; otherwise it trains SpyNet coarse to fine on the
train splits against ground-truth flow.
"""

import argparse
import json
import os
from pathlib import Path

import torch

from pipeline.config import load_params
from pipeline.flow import spynet_training_set
from pipeline.spynet import SpyNet, load_weights, train_spynet
from stages._cli import run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--sims", default="data/sims")
    parser.add_argument("--out", default="models/spynet")
    args = parser.parse_args()
    params = load_params(args.params)
    sp = params["flow"]["spynet"]
    torch.set_num_threads(int(params["parallel"]["n_jobs"]))
    torch.manual_seed(int(params["seed"]))  # the initial weights too: the same params give the same SpyNet
    model = SpyNet(levels=int(sp["levels"]))
    if sp.get("weights"):
        load_weights(model, sp["weights"])
        history, summary = [], {"source": str(sp["weights"])}
    else:
        tr = sp["train"]
        ones, twos, flows, weights = spynet_training_set(params, Path(args.sims))
        history = train_spynet(model, ones, twos, flows, [int(i) for i in tr["iterations"]], int(tr["batch_size"]),
                               float(tr["lr"]), int(params["seed"]), weights=weights, crop=int(tr["crop"]))
        summary = {"source": "trained", "pairs": len(ones), "final_loss": history[-1] if history else None}
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    tmp = out / "model.pt.tmp"
    torch.save({"state_dict": model.state_dict(), "levels": int(sp["levels"]), "scale": float(sp["scale"])}, tmp)
    os.replace(tmp, out / "model.pt")
    (out / "train.json").write_text(json.dumps({**summary, "loss": history}, indent=1))


if __name__ == "__main__":
    run(main)
