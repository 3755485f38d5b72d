"""DVC stage `report`: reports/README.md (the thesis's tables beside ours) and reports/figures/."""

from __future__ import annotations

import copy
import csv
import json
from pathlib import Path

import numpy as np

from pipeline.atomic import atomic_dir
from pipeline.camera import Camera
from pipeline.cnn import load_checkpoint
from pipeline.cnn_inputs import MAIN_INPUT
from pipeline.deanimate import Deanimator
from pipeline.evaluation import REPORT_STEPS
from pipeline.generate import simulate
from pipeline.precision import inference_dtype
from pipeline.report import animation, buffer_q_figure, document, error_figure, qualitative_figure
from pipeline.spynet import load_checkpoint as load_spynet
from stages import paths
from stages.common import stage_args

def load_json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


class Results:
    """What the evaluate, proposals and flow stages wrote under metrics/, by key (None where absent)."""

    def __init__(self, root: Path = paths.METRICS):
        self.root = Path(root)

    def eval(self, setting, flow, kind=MAIN_INPUT, estimator="ours", split="test") -> dict | None:
        return load_json(paths.evaluation(setting, flow, kind, estimator, root=self.root, split=split))

    def compare(self, setting, flow, kind=MAIN_INPUT, split="test") -> dict | None:
        """The paired bootstrap of ours against the thesis's estimator (pipeline.evaluation.bootstrap)."""
        return load_json(paths.evaluation(setting, flow, kind, "compare", root=self.root, split=split))

    def choices(self) -> dict | None:
        """The val-split measurements behind the tuned constants (experiments/choices.py)."""
        return load_json(paths.CHOICES)

    def buffer_q(self) -> dict | None:
        """Each buffer size's compare.json numbers on friction and mass_friction (experiments/buffer_q.py)."""
        return load_json(paths.BUFFER_Q)

    def training(self, setting, flow, kind=MAIN_INPUT) -> dict | None:
        """DVCLive's summary of a train stage (val_accuracy: the CNN alone on the val split)."""
        return load_json(paths.dvclive(setting, flow, kind) / "metrics.json")

    def proposals(self, setting, flow) -> dict | None:
        return load_json(paths.proposal_metrics(setting, flow, root=self.root))

    def flow(self, setting, flow) -> dict | None:
        return load_json(paths.flow_metrics(setting, flow, root=self.root))

    def steps(self, setting, flow, kind=MAIN_INPUT, estimator="ours") -> list[dict]:
        path = paths.evaluation(setting, flow, kind, estimator, "_steps.csv", root=self.root)
        if not path.is_file():
            return []
        with open(path) as fh:
            return [{k: float(v) if v not in ("", "None") else np.nan for k, v in row.items()}
                    for row in csv.DictReader(fh)]


def showcase(params: dict, setting: str, deanimator_for, num_balls: int = 7, start: int = 4):
    """A fresh n-sphere test scene de-animated by our method: (actual frames, predicted frames) t+q .. t+q+future."""
    p = copy.deepcopy(params)
    p["generate"]["num_balls"] = num_balls
    info, states, frames, masks = simulate(p, setting, "showcase", 0)
    q, future = int(params["buffer"]["q"]), int(params["buffer"]["future"])
    deanimator = deanimator_for(info)
    pred = deanimator.predict([frames[start + 1 + i] for i in range(q)], future, first=start + 1)
    rendered = deanimator.render(pred, list(range(future + 1)))
    last = start + q
    return [frames[last + k] for k in range(future + 1)], [rendered[k] for k in range(future + 1)]


def figures(params: dict, res: Results, flow: str, out: Path) -> None:
    """Figs 5.1-5.3 and one animation per setting, our estimator with the grid's first flow method."""
    error_figure(params, res, "position", "position error (px)", out / "position_error.png")
    error_figure(params, res, "velocity", "velocity error (px/frame)", out / "velocity_error.png")
    bq = res.buffer_q()
    if bq:
        buffer_q_figure(bq, out / "buffer_q.png")
    spynet = load_spynet(paths.SPYNET) if flow == "spynet" else None
    panels = {}
    for setting in params["grid"]["settings"]:
        cnn, meta = load_checkpoint(paths.model(setting, flow, MAIN_INPUT), setting, MAIN_INPUT)
        make = lambda info: Deanimator(cnn, meta, params, Camera.from_json(info["camera"]), int(info["fps"]),  # noqa: E731
                                       flow, "ours", spynet)
        actual, predicted = showcase(params, setting, make)
        panels[setting] = (actual, predicted)
        animation(actual, predicted, out / f"rollout_{setting}.gif", int(params["generate"]["fps"]))
    qualitative_figure(panels, REPORT_STEPS, out / "qualitative.png")


def main(argv: list[str]) -> None:
    args, params = stage_args(__doc__, argv, out=str(paths.REPORTS))
    inference_dtype(params["evaluate"]["precision"])  # before any work: bfloat16 where it cannot run
    res, flow = Results(), params["grid"]["flows"][0]
    with atomic_dir(args.out) as tmp:
        (tmp / "figures").mkdir()
        figures(params, res, flow, tmp / "figures")
        (tmp / "README.md").write_text(document(params, res, json.loads(paths.PUBLISHED.read_text()), flow))
