"""DVC stage `evaluate@<setting>-<flow>-<input>`: metrics/<setting>/<flow>/<input>/{ours,thesis}.json and step curves.

One stage scores both estimators (ours, the thesis's) on the same test windows with the same CNN.
"""

from __future__ import annotations

import csv
import io
import json
from pathlib import Path

from tqdm import tqdm

from pipeline.atomic import write_text
from pipeline.camera import Camera
from pipeline.cnn import load_checkpoint
from pipeline.dataset import load_info, load_simulation, sim_dirs
from pipeline.deanimate import ESTIMATORS, Deanimator, inference_threads
from pipeline.errors import DataError
from pipeline.evaluation import Score, score_window
from pipeline.precision import inference_dtype
from pipeline.scene import check_setting
from pipeline.spynet import load_checkpoint as load_spynet
from pipeline.windows import window_starts
from stages import paths
from stages.common import stage_args


def evaluate_split(params: dict, setting: str, deanimators: dict[str, Deanimator], sims_root: Path,
                   progress: bool = True) -> dict[str, tuple[dict, list]]:
    """{estimator: (metrics, per-step rows for the plots)} over the windows of one split's simulations."""
    q, future = int(params["buffer"]["q"]), int(params["buffer"]["future"])
    scores = {name: Score(future) for name in deanimators}
    split = Path(sims_root).name
    camera = None
    for sim_dir in tqdm(sim_dirs(sims_root), desc=f"evaluate {setting}", unit="sim", disable=not progress):
        info = load_info(sim_dir)
        starts = window_starts(params["seed"], setting, split, int(info["index"]),
                               int(params["flow"]["windows"][split]), int(info["num_frames"]), q, future)
        ids = sorted({int(t) + 1 + i for t in starts for i in range(q)})  # the buffers (t+q: the reconstruction)
        sim = load_simulation(sim_dir, frame_ids=ids, with_masks=False)
        camera, frames = sim.camera, dict(zip(ids, sim.frames))
        for t in map(int, starts):
            score_window(scores, deanimators, sim, frames, t, q, future)
    if camera is None or not scores[next(iter(scores))].timings:
        raise DataError(f"{sims_root}: no windows to evaluate")
    mm_per_px = 1000.0 / camera.pixels_per_metre
    return {name: (score.metrics(mm_per_px), score.errors.rows()) for name, score in scores.items()}


def steps_csv(rows: list[dict]) -> str:
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return text.getvalue()


def main(argv: list[str]) -> None:
    args, params = stage_args(__doc__, argv, "setting", "flow", "input")
    inference_dtype(params["evaluate"]["precision"])  # before any work: bfloat16 where it cannot run
    check_setting(args.setting)
    inference_threads(int(params["cpu"]["threads"]))
    cnn, meta = load_checkpoint(paths.model(args.setting, args.flow, args.input), args.setting, args.input)
    if meta["flow"] != args.flow:
        raise DataError(f"{paths.model(args.setting, args.flow, args.input)}: checkpoint is for flow "
                        f"{meta['flow']!r}, not {args.flow!r}")
    sims = paths.sims(args.setting, "test")
    first = sim_dirs(sims)
    if not first:
        raise DataError(f"{sims}: no test simulations")
    info = load_info(first[0])
    flow_metrics = paths.flow_metrics(args.setting, args.flow)
    if not flow_metrics.is_file():
        raise DataError(f"{flow_metrics}: missing (run the flow stage)")
    flow_epe = json.loads(flow_metrics.read_text())["flow_epe"]
    spynet = load_spynet(paths.SPYNET) if args.flow == "spynet" else None
    camera = Camera.from_json(info["camera"])
    deanimators = {est: Deanimator(cnn, meta, params, camera, int(info["fps"]), args.flow, est, spynet)
                   for est in ESTIMATORS}
    for est, (metrics, rows) in evaluate_split(params, args.setting, deanimators, sims).items():
        metrics["flow_epe"] = flow_epe
        write_text(paths.evaluation(args.setting, args.flow, args.input, est), json.dumps(metrics, indent=2) + "\n")
        write_text(paths.evaluation(args.setting, args.flow, args.input, est, "_steps.csv"), steps_csv(rows))
        print(est, json.dumps({k: metrics[k] for k in ("detection", "label_accuracy", "recon_mse", "inference_s")}))
