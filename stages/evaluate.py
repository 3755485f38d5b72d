"""DVC stage `evaluate@<setting>-<flow>-<input>`: metrics/<setting>/<flow>/<input>/: per split (val in val/)
{ours,thesis}.json and compare.json (ours against the thesis's estimator, paired bootstrap over simulations);
the test split's step curves and headline.json (what `dvc metrics diff` shows).

One stage scores both estimators on the same windows with the same CNN: the simulations on joblib's
workers, then the time per prediction apart, on `evaluate.timed_windows` test windows in this process
alone (scored in parallel, predictions would be timed against each other).
"""

from __future__ import annotations

import csv
import io
import json
import zlib
from collections import OrderedDict
from pathlib import Path

from pipeline.atomic import write_text
from pipeline.camera import Camera
from pipeline.cnn import load_checkpoint
from pipeline.config import positive
from pipeline.dataset import load_info, load_simulation, sim_dirs
from pipeline.deanimate import ESTIMATORS, Deanimator, estimator_parts, inference_threads
from pipeline.errors import DataError
from pipeline.evaluation import Score, bootstrap, score_window, timed_predictions, timing
from pipeline.precision import inference_dtype
from pipeline.scene import SCORED_SPLITS, check_setting
from pipeline.spynet import load_checkpoint as load_spynet
from pipeline.windows import window_starts
from stages import paths
from stages.common import parallel_map, stage_args, worker_threads

# Per process: a worker scores many simulations with the same networks. A sweep (experiments.choices) scores
# one params after another in the same workers, so the few latest are kept, not every one it has scored.
_DEANIMATORS: OrderedDict = OrderedDict()
CACHED = 4


def deanimators(params: dict, setting: str, flow: str, input_name: str, info: dict,
                 estimators=ESTIMATORS) -> dict[str, Deanimator]:
    """The estimators' de-animators for a simulation's camera, each built once per process and params."""
    key = (setting, flow, input_name, json.dumps(info["camera"], sort_keys=True), int(info["fps"]),
           json.dumps(params, sort_keys=True))  # a caller may score other params in the same workers
    built = _DEANIMATORS.setdefault(key, {})
    _DEANIMATORS.move_to_end(key)
    while len(_DEANIMATORS) > CACHED:
        _DEANIMATORS.popitem(last=False)
    missing = [est for est in estimators if est not in built]
    if missing:
        cnn, meta = load_checkpoint(paths.model(setting, flow, input_name), setting, input_name)
        spynet = load_spynet(paths.SPYNET) if flow == "spynet" else None
        camera = Camera.from_json(info["camera"])
        built.update({est: Deanimator(cnn, meta, params, camera, int(info["fps"]), flow, est, spynet)
                      for est in missing})
    return {est: built[est] for est in estimators}


def sim_windows(params: dict, setting: str, split: str, sim_dir: Path):
    """(the simulation with its buffer frames loaded, {frame index: RGB}, its window starts)."""
    q, future = int(params["buffer"]["q"]), int(params["buffer"]["future"])
    info = load_info(sim_dir)
    starts = window_starts(params["seed"], setting, split, int(info["index"]), int(params["flow"]["windows"][split]),
                           int(info["num_frames"]), q, future)
    ids = sorted({int(t) + 1 + i for t in starts for i in range(q)})  # the buffers (t+q: the reconstruction)
    sim = load_simulation(sim_dir, frame_ids=ids, with_masks=False)
    return sim, dict(zip(ids, sim.frames)), [int(t) for t in starts]


def sim_scores(sim_dir: Path, params: dict, setting: str, flow: str, input_name: str, split: str,
               estimators=ESTIMATORS) -> dict[str, Score]:
    """{estimator: Score} over one simulation's windows (a worker's job)."""
    inference_threads(worker_threads(params))
    return scored_windows(params, setting, split, sim_dir,
                          deanimators(params, setting, flow, input_name, load_info(sim_dir), estimators))


def scored_windows(params: dict, setting: str, split: str, sim_dir: Path, dean: dict) -> dict[str, Score]:
    """{name: Score} over one simulation's windows, each de-animator of `dean` ({name: Deanimator}) on every one
    (experiments.choices also scores ours under two params side by side)."""
    q, future = int(params["buffer"]["q"]), int(params["buffer"]["future"])
    sim, frames, starts = sim_windows(params, setting, split, sim_dir)
    scores = {name: Score(future) for name in dean}
    for t in starts:
        score_window(scores, dean, sim, frames, t, q, future)
    return scores


def seed_for(params: dict, *names: str) -> int:
    return zlib.crc32("/".join([str(params["seed"]), *names]).encode())


def evaluate_split(params: dict, setting: str, flow: str, input_name: str, split: str, progress: bool = True,
                   estimators=ESTIMATORS):
    """One split: ({estimator: merged Score}, the paired bootstrap over its simulations, mm per pixel,
    {estimator: [each simulation's Score.terms()]}: what another pairing (experiments.choices) resamples).
    `estimators`: a subset scores each of them as the whole set does (experiments.choices scores ours alone
    where it reads ours alone)."""
    root = paths.sims(setting, split)
    dirs = sim_dirs(root)
    if not dirs:
        raise DataError(f"{root}: no {split} simulations")
    jobs = [(d, params, setting, flow, input_name, split, tuple(estimators)) for d in dirs]
    future = int(params["buffer"]["future"])
    merged = {est: Score(future) for est in estimators}
    terms = {est: [] for est in estimators}
    for scores in parallel_map(sim_scores, jobs, params["parallel"], f"evaluate {setting}/{flow}/{split}", progress):
        for est, score in scores.items():
            terms[est].append(score.terms())
            merged[est].merge(score)
    if not merged[estimators[0]].recon:
        raise DataError(f"{root}: no windows to evaluate")
    draws = int(params["evaluate"]["bootstrap"])
    compare = bootstrap(terms, draws, seed_for(params, setting, flow, input_name, split))
    camera = Camera.from_json(load_info(dirs[0])["camera"])
    return merged, compare, 1000.0 / camera.pixels_per_metre, terms


def time_split(params: dict, setting: str, flow: str, input_name: str, split: str) -> dict:
    """The timed pass: the first `evaluate.timed_windows` windows of the split, in simulation order."""
    count, q, future = int(params["evaluate"]["timed_windows"]), int(params["buffer"]["q"]), int(params["buffer"]["future"])
    inference_threads(int(params["cpu"]["threads"]))  # this process alone: every thread (cpu.threads)
    buffers, dean = [], None
    for sim_dir in sim_dirs(paths.sims(setting, split)):
        _, frames, starts = sim_windows(params, setting, split, sim_dir)
        dean = dean or deanimators(params, setting, flow, input_name, load_info(sim_dir))
        buffers += [([frames[t + 1 + i] for i in range(q)], t + 1) for t in starts]
        if len(buffers) >= count:
            break
    timed = timed_predictions(dean, buffers[:count], future)
    return timing(timed, int(params["evaluate"]["bootstrap"]), seed_for(params, setting, flow, input_name, "time"))


def steps_csv(rows: list[dict]) -> str:
    text = io.StringIO(newline="")
    writer = csv.DictWriter(text, fieldnames=list(rows[0]))
    writer.writeheader()
    writer.writerows(rows)
    return text.getvalue()


HEADLINE = {"label_accuracy": ("label_accuracy",), "detection_f1": ("detection", "f1"),
            "detection_miou": ("detection", "miou"), "position_1": ("position_error", "1", "mean"),
            "position_20": ("position_error", "20", "mean"), "position_20_median": ("position_error", "20", "median"),
            "velocity_1": ("velocity_error", "1", "mean"),
            "recon_mse": ("recon_mse",)}


def headline(metrics: dict[str, dict]) -> dict:
    """The few numbers per estimator that `dvc metrics diff` and `dvc exp show` show by default."""
    def pick(m, keys):
        for k in keys:
            m = m[k] if m is not None else None
        return m
    return {est: {**{name: pick(m, keys) for name, keys in HEADLINE.items()},
                  **({"time_ms": 1e3 * m["inference_s"]["mean"]} if "inference_s" in m else {})}
            for est, m in metrics.items()}


def check(params: dict) -> None:
    for key in ("evaluate.timed_windows", "evaluate.bootstrap"):
        positive(params, key, int)
    estimator_parts("ours", params["evaluate"])  # before any work


def main(argv: list[str]) -> None:
    args, params = stage_args(__doc__, argv, "setting", "flow", "input")
    inference_dtype(params["evaluate"]["precision"])  # before any work: bfloat16 where it cannot run
    check_setting(args.setting)
    check(params)
    _, meta = load_checkpoint(paths.model(args.setting, args.flow, args.input), args.setting, args.input)
    if meta["flow"] != args.flow:
        raise DataError(f"{paths.model(args.setting, args.flow, args.input)}: checkpoint is for flow "
                        f"{meta['flow']!r}, not {args.flow!r}")
    flow_metrics = paths.flow_metrics(args.setting, args.flow)
    if not flow_metrics.is_file():
        raise DataError(f"{flow_metrics}: missing (run the flow stage)")
    flow_epe = json.loads(flow_metrics.read_text())["flow_epe"]
    cell = (args.setting, args.flow, args.input)
    heads = {}
    for split in SCORED_SPLITS:
        scores, compare, mm_per_px, _ = evaluate_split(params, *cell, split)
        epe = {"flow_epe": flow_epe[split]} if split in flow_epe else {}  # where the flow stage stores flows (val)
        metrics = {est: {**score.metrics(mm_per_px), **epe} for est, score in scores.items()}
        if split == "test":
            times = time_split(params, *cell, split)
            compare["inference_s"] = {**{est: {"value": times[est]["mean"], "ci": times[est]["ci"]}
                                         for est in ESTIMATORS},
                                      **{k: v for k, v in times.items() if k not in ESTIMATORS}}
            for est, score in scores.items():
                metrics[est]["inference_s"] = {k: times[est][k] for k in ("mean", "sd", "windows", "breakdown")}
                write_text(paths.evaluation(*cell, est, "_steps.csv"), steps_csv(score.errors.rows()))
        for est in ESTIMATORS:
            write_text(paths.evaluation(*cell, est, split=split), json.dumps(metrics[est], indent=2) + "\n")
        write_text(paths.evaluation(*cell, "compare", split=split), json.dumps(compare, indent=2) + "\n")
        heads[split] = headline(metrics)
        print(split, json.dumps(heads[split]))
    write_text(paths.evaluation(*cell, "headline"), json.dumps(heads, indent=2) + "\n")
