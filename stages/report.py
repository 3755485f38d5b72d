"""DVC stage `report`: reports/README.md (the thesis's tables beside ours) and reports/figures/."""

import argparse
import os
import shutil
from pathlib import Path

import torch

from pipeline.camera import Camera
from pipeline.cnn import load_checkpoint
from pipeline.config import load_params
from pipeline.deanimate import Deanimator
from pipeline.flow import load_spynet
from pipeline.report import (Results, animation, error_figure, markdown, qualitative_figure, showcase,
                             worse_than_baseline, worse_than_thesis)
from stages._cli import run

STEPS = (1, 5, 10, 20)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--params", default="params.yaml")
    parser.add_argument("--out", default="reports")
    args = parser.parse_args()
    params = load_params(args.params)
    torch.set_num_threads(int(params["parallel"]["n_jobs"]))
    out = Path(args.out)
    tmp = out.with_name(out.name + ".tmp")
    shutil.rmtree(tmp, ignore_errors=True)
    (tmp / "figures").mkdir(parents=True)
    res = Results(Path("metrics"))
    error_figure(params, res, "position", "position error (px)", tmp / "figures" / "position_error.png")
    error_figure(params, res, "velocity", "velocity error (px/frame)", tmp / "figures" / "velocity_error.png")

    flow = params["grid"]["flows"][0]
    spynet = load_spynet("models/spynet/model.pt") if flow == "spynet" else None
    panels = {}
    for setting in params["grid"]["settings"]:
        cnn, meta = load_checkpoint(Path("models") / setting / flow / "buffer_flow" / "model.pt", setting, "buffer_flow")
        make = lambda info: Deanimator(cnn, meta, params, Camera.from_json(info["camera"]), int(info["fps"]),  # noqa: E731
                                       flow, "ours", spynet)
        actual, predicted = showcase(params, setting, make)
        panels[setting] = (actual, predicted)
        animation(actual, predicted, tmp / "figures" / f"rollout_{setting}.gif", int(params["generate"]["fps"]))
    qualitative_figure(panels, STEPS, tmp / "figures" / "qualitative.png")

    text = markdown(params, res)
    figures = ["", "## Figures", "",
               "Position and velocity error against the future step, ± SD over spheres (Figs 5.1, 5.2):", "",
               "![position error](figures/position_error.png)", "", "![velocity error](figures/velocity_error.png)", "",
               f"Actual and predicted frames at t+q+{', '.join(map(str, STEPS))} for a fresh 7-sphere test scene per "
               f"setting, our estimator with {flow} flow (Fig 5.3):", "", "![qualitative](figures/qualitative.png)", "",
               "Animations (actual | predicted, 20 future frames): " +
               ", ".join(f"[{s}](figures/rollout_{s}.gif)" for s in params["grid"]["settings"]), ""]
    worse = worse_than_thesis(params, res)
    notes = ["## Still worse than the thesis", ""] + ([f"- {w}" for w in worse] or ["- nothing in these tables."]) + [""]
    behind = worse_than_baseline(params, res)
    notes += ["## Where our estimator trails the thesis's estimator in this run", "",
              "Same windows, same CNN, every evaluated row of the grid.", ""]
    notes += [f"- {w}" for w in behind] or ["- nowhere: ours is at least as good in every row and every column."]
    notes += [""]
    (tmp / "README.md").write_text(text + "\n".join(figures) + "\n" + "\n".join(notes))
    shutil.rmtree(out, ignore_errors=True)
    os.replace(tmp, out)


if __name__ == "__main__":
    run(main)
