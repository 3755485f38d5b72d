"""The val-split numbers behind the default profile's tuned constants: experiments/choices.json.

Run after `make run` (it reads data/ and models/): `.venv/bin/python -m experiments.choices`. Every number
is measured on the val split through the pipeline's own functions; the report's "How choices were made"
section prints them beside the constant each one chose. The CNN runs retrain the default regime with one
thing changed and score the CNN alone on the val split's matched proposals (what the train stage logs as
val_accuracy, the default's number); the learning curve varies the iterations and the train simulations.
"""

from __future__ import annotations

import copy
import json
import subprocess
from pathlib import Path

from pipeline.config import load_params
from pipeline.cpu import pin

PARAMS = load_params("params.yaml")
pin(PARAMS["cpu"])  # the stages' arithmetic, before numpy, OpenCV and torch load

import numpy as np  # noqa: E402

from pipeline.atomic import write_text  # noqa: E402
from pipeline.cnn import load_checkpoint  # noqa: E402
from pipeline.cnn_inputs import MAIN_INPUT, flow_channels  # noqa: E402
from pipeline.dataset import load_info, load_simulation, sim_dirs  # noqa: E402
from pipeline.deanimate import ESTIMATORS, PARTS  # noqa: E402
from pipeline.evaluation import contact_speed  # noqa: E402
from pipeline.flow import downscale_flow, ground_truth_flow, upscale_flows  # noqa: E402
from pipeline.motion import COLLISION  # noqa: E402
from pipeline.scene import label_table  # noqa: E402

OUT = Path("experiments/choices.json")
SPLIT = "val"
OURS = ("ours",)  # the estimators a sweep scores: it reads ours alone (the ablation's configured row reads both)
# What each choice's paired interval covers (pipeline.evaluation.STATISTICS): a difference is a win only where
# its interval excludes zero.
PAIRED = ("label_accuracy", "position.1", "position.20")


def paired(terms: dict[str, list], chosen: str, params: dict, name: str, same_run: dict | None = None) -> dict:
    """Each value's difference from the configured one (`chosen`) on the val simulations of every setting together
    ({value: their Score.terms()}, the same simulations in the same order): {value: {statistic: the value minus
    the configured one, the 95% interval of the paired bootstrap over simulations, its verdict}} (PAIRED). Over
    each run's own matched spheres, but for the values of `same_run` ({value: the configured one's terms scored
    in that value's run}): over the true spheres both matched (pipeline.evaluation.COMMON), their number beside."""
    from pipeline.evaluation import bootstrap
    from stages.evaluate import seed_for

    if chosen not in terms:  # a sweep that leaves the configured value out pairs nothing
        return {}
    out, draws, same_run = {}, int(params["evaluate"]["bootstrap"]), same_run or {}
    for value in (v for v in terms if v != chosen):
        got = bootstrap({value: terms[value], chosen: same_run.get(value, terms[chosen])}, draws,
                        seed_for(params, "choices", name, value), common=value in same_run)
        out[value] = {stat: got[stat][f"{value}_minus_{chosen}"] for stat in PAIRED}
        if value in same_run:  # how many true spheres both matched
            out[value]["spheres"] = got[PAIRED[-1]]["common"]["spheres"]
    return out


def farneback_scales(params: dict, settings, scales) -> dict:
    """Farnebäck's EPE in the sphere masks and over the frame on the val windows' pairs, for each scale."""
    from stages.common import parallel_map
    from stages.flow import sim_flows

    out = {}
    for scale in scales:
        p = copy.deepcopy(params)
        p["flow"]["farneback"]["scale"] = float(scale)
        for setting in settings:
            jobs = [(d, setting, SPLIT, p, "farneback") for d in sim_dirs(Path("data/sims") / setting / SPLIT)]
            sums = sum(r[4] for r in parallel_map(sim_flows, jobs, p["parallel"], f"farneback {scale} {setting}"))
            out.setdefault(str(scale), {})[setting] = {"mask": sums[0] / sums[1], "frame": sums[2] / sums[3]}
    return out


def spynet_runs(params: dict, settings, variants: dict) -> dict:
    """SpyNet trained as the train_spynet stage trains it with changes ({name: {flow.spynet or
    flow.spynet.train key: value}}; train_s includes reading the pairs), then its EPE on the val windows'
    pairs and the milliseconds per pair (`spynet_measured`): what a finer scale, a longer training or a
    schedule buys the thesis's estimator."""
    import time

    from pipeline.spynet import learned_levels, load_checkpoint as load_spynet
    from stages import paths
    from stages.train_spynet import trained_spynet

    out = {}
    for name, change in variants.items():
        p = copy.deepcopy(params)
        sp = p["flow"]["spynet"]
        for key, value in change.items():
            (sp["train"] if key in sp["train"] else sp)[key] = value
        if change:
            began = time.perf_counter()
            model, summary = trained_spynet(p, Path("data/sims"))
            trained = time.perf_counter() - began
            learned = learned_levels(summary["levels"])
        else:  # the train_spynet stage's own
            model, trained = load_spynet(paths.SPYNET), None
            learned = learned_levels(json.loads((paths.SPYNET.parent / "train.json").read_text()).get("levels", []))
        out[name] = {**change, "train_s": trained, "learned_levels": learned, **spynet_measured(model, p, settings, name)}
        print("spynet", name, out[name], flush=True)
    return out


def spynet_measured(model, params: dict, settings, name: str) -> dict:
    """A SpyNet's EPE on the val windows' pairs, in the sphere masks and over the frame, and the milliseconds
    per pair (the median of 20 pairs, one at a time, this process alone)."""
    import time

    import torch

    from pipeline.flow import gray, spynet_flows
    from stages.common import parallel_map
    from stages.flow import sim_flows

    model.eval()
    row = {"first_level": model.first, "epe": {}}
    for setting in settings:
        jobs = [(d, setting, SPLIT, params, "spynet", model) for d in sim_dirs(Path("data/sims") / setting / SPLIT)]
        sums = sum(r[4] for r in parallel_map(sim_flows, jobs, params["parallel"], f"spynet {name} {setting}"))
        row["epe"][setting] = {"mask": sums[0] / sums[1], "frame": sums[2] / sums[3]}
    frames = gray(load_simulation(sim_dirs(Path("data/sims") / settings[0] / SPLIT)[0], frame_ids=[1, 2],
                                  with_masks=False).frames)
    scale, took = float(params["flow"]["spynet"]["scale"]), []  # the median: one pair's time, not a stall's
    with torch.inference_mode():
        spynet_flows(model, frames[:1], frames[1:], scale)  # warm-up
        for _ in range(20):
            began = time.perf_counter()
            spynet_flows(model, frames[:1], frames[1:], scale)
            took.append(time.perf_counter() - began)
    row["ms_per_pair"] = 1e3 * float(np.median(took))
    return row


def spynet_levels(params: dict, settings) -> dict:
    """The train_spynet stage's SpyNet with the levels it runs (`flow.spynet.train.skip_unlearned`: from the
    coarsest that learned) and with every level run, as trained (only which levels run differs)."""
    from pipeline.spynet import load_checkpoint as load_spynet
    from stages import paths

    model = load_spynet(paths.SPYNET)
    configured = model.first
    out = {f"from level {configured} (configured)": spynet_measured(model, params, settings, "configured")}
    if configured:
        model.first = 0
        out["with every level"] = spynet_measured(model, params, settings, "every level")
    return out


def resized_truth(sim_dir: Path, setting: str, params: dict, scales) -> dict:
    """EPE sums (stages.flow.epe_sums) of one val simulation's window pairs for the zero flow and for the true
    flow resized by each scale and back, as SpyNet's target and output are: what no network can undo."""
    from stages.flow import epe_sums, window_pairs

    _, pairs, sim, at = window_pairs(sim_dir, setting, SPLIT, params, with_masks=True)
    centres = sim.positions_px()
    truth = [np.stack([ground_truth_flow(sim.masks[at[int(x) + d]], centres[:, int(x) + d], centres[:, int(x) + 1 - d])
                       for x in pairs]) for d in (0, 1)]  # forward, backward
    h, w = truth[0].shape[1:3]
    out = {"zero flow": epe_sums(sim, at, pairs, *[np.zeros_like(t) for t in truth])}
    for s in scales:
        resized = [upscale_flows(np.stack([downscale_flow(f, s) for f in t]), h, w) for t in truth]
        out[f"scale {s:g}"] = epe_sums(sim, at, pairs, *resized)
    return out


def spynet_floor(params: dict, settings) -> dict:
    """The mask EPE, val, of the zero flow (a network whose output died) and of the true flow through
    SpyNet's resize at its scale and twice it (a floor at that scale)."""
    from stages.common import parallel_map

    scale = float(params["flow"]["spynet"]["scale"])
    scales = sorted({scale, min(1.0, 2 * scale)})  # one scale where SpyNet already runs at full size
    out = {}
    for setting in settings:
        jobs = [(d, setting, params, scales) for d in sim_dirs(Path("data/sims") / setting / SPLIT)]
        for sums in parallel_map(resized_truth, jobs, params["parallel"], f"resized truth {setting}", False):
            for name, x in sums.items():
                out.setdefault(name, {}).setdefault(setting, np.zeros(4))
                out[name][setting] += x
    return {name: {s: {"mask": x[0] / x[1], "frame": x[2] / x[3]} for s, x in by.items()} for name, by in out.items()}


def cnn_runs(params: dict, settings, flow: str, variants: dict) -> dict:
    """CNN-alone val accuracy of the default regime with each variant's changes ({name: {train key: value}};
    `train_sims` keeps the first n train simulations)."""
    import torch

    from pipeline.training import evaluate_accuracy, train_classifier
    from stages.train import build_dataset

    torch.set_num_threads(int(params["cpu"]["threads"]))
    out = {}
    for setting in settings:
        data = {}
        for name, change in variants.items():
            tr = {**params["train"], **{k: v for k, v in change.items() if k != "train_sims"}}
            key = (tr["crop"], tr["size"])
            if key not in data:
                data[key] = (build_dataset(setting, flow, "train", params, MAIN_INPUT, tr),
                             build_dataset(setting, flow, SPLIT, params, MAIN_INPUT, tr))
            (x, y), (xv, yv) = data[key]
            if "train_sims" in change:  # the rows of the first n simulations (build_dataset keeps sim order)
                keep = _first_sims(setting, flow, params, change["train_sims"])
                x, y = x[keep], y[keep]
            model = train_classifier(x, y, xv, yv, len(label_table(setting, params["world"])), tr, int(params["seed"]),
                                     flows=flow_channels("buffer_flow", int(params["buffer"]["q"])))
            out.setdefault(setting, {})[name] = {"val_accuracy": evaluate_accuracy(model, xv, yv)[1],
                                                 "train_samples": len(x), **change}
            print(setting, name, out[setting][name], flush=True)
    return out


def _first_sims(setting: str, flow: str, params: dict, n: int) -> np.ndarray:
    from stages.train import read_proposals

    table = read_proposals(Path("data/proposals") / setting / flow / "train.parquet", "ours")
    table = table[table["gt_ball"] >= 0].sort_values(["sim", "window", "proposal", "frame"])
    sims = table.drop_duplicates(["sim", "window", "proposal"])["sim"].to_numpy()
    kept = np.unique(sims)[:n]
    return np.flatnonzero(sims <= kept[-1])


def detector_inputs(params: dict, settings, flows) -> dict:
    """The committed CNN (trained on our proposals) on the val spheres both detectors matched, fed our circles
    and the thesis detector's (~0.39 px larger): does training on ours only cost the thesis's estimator?"""
    import torch

    from pipeline.training import evaluate_accuracy
    from stages.train import read_proposals, sim_inputs

    q, tr, out = int(params["buffer"]["q"]), params["train"], {}
    for setting in settings:
        for flow in flows:
            model, _ = load_checkpoint(Path("models") / setting / flow / MAIN_INPUT / "model.pt", setting, MAIN_INPUT)
            source = Path("data/proposals") / setting / flow / f"{SPLIT}.parquet"
            tables = {d: read_proposals(source, d) for d in ("ours", "thesis")}
            tables = {d: t[t["gt_ball"] >= 0] for d, t in tables.items()}
            keys = [set(map(tuple, t[["sim", "window", "gt_ball"]].drop_duplicates().to_numpy())) for t in tables.values()]
            both = keys[0] & keys[1]
            row = {"spheres": len(both)}
            for detector, table in tables.items():
                inside = [tuple(k) in both for k in table[["sim", "window", "gt_ball"]].to_numpy()]
                xs, ys = [], []
                for s, rows in table[inside].groupby("sim", sort=True):
                    x, y = sim_inputs(Path("data/sims") / setting / SPLIT / f"sim-{s:05d}",
                                      Path("data/flow") / setting / flow / SPLIT / f"sim-{s:05d}.npz", rows, q,
                                      "buffer_flow", int(tr["crop"]), int(tr["size"]))
                    xs += x
                    ys += y
                with torch.no_grad():
                    row[detector] = evaluate_accuracy(model, np.stack(xs).astype(np.float32), np.asarray(ys))[1]
            out.setdefault(setting, {})[flow] = row
    return out


def appearance_and_motion(params: dict, settings) -> dict:
    """What the evidence's noise levels stand for, on the val split: the chromaticity error of our proposals'
    mean colour, the share of spheres slipping at t+q (contact-point speed > 0.02 m/s), the share of
    windows whose buffer holds a collision (a sphere's true speed between the buffer frames changes by more than
    pipeline.motion.COLLISION, 3 px/frame², more than friction can) and the share of spheres that met nothing
    from their launch to t+q (no such change since the clip's first frame)."""
    import pandas as pd

    out = {}
    for setting in settings:
        table = pd.read_parquet(Path("data/proposals") / setting / "farneback" / f"{SPLIT}.parquet")
        table = table[(table["detector"] == "ours") & (table["gt_ball"] >= 0)].drop_duplicates(["sim", "window", "proposal"])
        chroma_err, slipping, collisions, windows, untouched = [], [], 0, 0, []
        q = int(params["buffer"]["q"])
        for sim_index, rows in table.groupby("sim"):
            folder = Path("data/sims") / setting / SPLIT / f"sim-{int(sim_index):05d}"
            info = load_info(folder)
            sim = load_simulation(folder, images=False)
            for _, r in rows.iterrows():
                true = np.asarray(info[str(int(r["gt_ball"]))]["color"], float)
                seen = np.array([r["red"], r["green"], r["blue"]])
                chroma_err.append(np.abs(seen / seen.sum() - true / true.sum()).max())
            speed = np.linalg.norm(np.diff(sim.positions_px(), axis=1), axis=-1)  # (n, T-1) px/frame
            for t in sorted(set(rows["window"].astype(int))):
                windows += 1
                collisions += bool((np.abs(np.diff(speed[:, t + 1:t + q], axis=1)) > COLLISION).any())
                radius = np.array([sim.balls[i].radius for i in range(len(sim.balls))])
                slipping += (contact_speed(sim.states[:, t + q], radius) > 0.02).tolist()
                untouched += (np.abs(np.diff(speed[:, :t + q], axis=1)) <= COLLISION).all(axis=1).tolist()
        out[setting] = {"chroma_error": {"mean": float(np.mean(chroma_err)), "p95": float(np.percentile(chroma_err, 95))},
                        "slipping_share": float(np.mean(slipping)), "collision_windows_share": collisions / windows,
                        "launch_share": float(np.mean(untouched))}
    return out


def calibration(params: dict, settings) -> dict:
    """Ours on the val windows (farneback) with and without `evaluate.calibrate`: reconstruction MSE, detection
    mIoU and the step-20 position error, each setting."""
    from stages.evaluate import evaluate_split

    out = {}
    for setting in settings:
        out[setting] = {}
        for on in (False, True):
            p = copy.deepcopy(params)
            p["evaluate"]["calibrate"] = on
            scores, _, mm, _ = evaluate_split(p, setting, "farneback", MAIN_INPUT, SPLIT, progress=False,
                                              estimators=OURS)
            m = scores["ours"].metrics(mm)
            out[setting][str(on).lower()] = {"recon_mse": m["recon_mse"], "miou": m["detection"]["miou"],
                                             "position_20": m["position_error"]["20"]["mean"],
                                             "position_20_median": m["position_error"]["20"]["median"]}
    return {"settings": out}


def spin_choice(params: dict, settings) -> dict:
    """Ours on the val windows (farneback) with each `evaluate.spin`: the position error at steps 1 and 20 (mean,
    median), the spin error at t+q (rad/s) and how often ours says rightly whether a sphere slips, each setting."""
    from pipeline.deanimate import SPINS
    from stages.evaluate import evaluate_split

    out = {}
    for setting in settings:
        out[setting] = {}
        for spin in SPINS:
            p = copy.deepcopy(params)
            p["evaluate"]["spin"] = spin
            scores, _, mm, _ = evaluate_split(p, setting, "farneback", MAIN_INPUT, SPLIT, progress=False,
                                              estimators=OURS)
            m = scores["ours"].metrics(mm)
            out[setting][spin] = {"position_1": m["position_error"]["1"]["mean"],
                                  "position_20": m["position_error"]["20"]["mean"],
                                  "position_20_median": m["position_error"]["20"]["median"],
                                  "spin_error": m["spin_error"]["mean"], "slip_accuracy": m["slip_accuracy"]}
    return {"settings": out}


def beside_configured(sim_dir: Path, params: dict, switched: dict, setting: str) -> dict:
    """{"ours": Score, "switched": Score} over one val simulation's windows (farneback): ours as configured and
    ours under the `switched` params de-animate each window in one run, so that their common tallies are over the
    true spheres both matched (`ablation`'s job)."""
    from pipeline.deanimate import inference_threads
    from stages.common import worker_threads
    from stages.evaluate import deanimators, scored_windows

    inference_threads(worker_threads(params))
    info = load_info(sim_dir)
    return scored_windows(params, setting, SPLIT, sim_dir,
                          {name: deanimators(p, setting, "farneback", MAIN_INPUT, info, OURS)["ours"]
                           for name, p in (("ours", params), ("switched", switched))})


def own_sums(terms: dict) -> dict:
    """A Score.terms() without its sums over the spheres every de-animator matched: what scoring beside another
    de-animator must leave as it is."""
    return {k: v for k, v in terms.items() if "_common" not in k}


def ablation(params: dict, settings) -> dict:
    """Ours on the val windows (farneback) as configured, and with each of its parts (pipeline.deanimate.PARTS)
    switched to its other choice in turn: label accuracy, detection mIoU, position error at steps 1 and 20,
    velocity error at step 1, reconstruction MSE, each setting; the thesis's estimator (every part its own)
    beside them. Each switched part is scored beside ours as configured, and paired with it over the true
    spheres both matched (`detector: thesis` misses some)."""
    from pipeline.evaluation import Score
    from pipeline.report import ablation_row as row
    from stages import paths
    from stages.common import parallel_map
    from stages.evaluate import evaluate_split

    out, pooled, beside = {}, {}, {}
    for setting in settings:
        scores, _, mm, terms = evaluate_split(params, setting, "farneback", MAIN_INPUT, SPLIT, progress=False)
        out[setting] = {"ours": row(scores["ours"].metrics(mm)), "thesis": row(scores["thesis"].metrics(mm))}
        for est in ESTIMATORS:
            pooled.setdefault(est, []).extend(terms[est])
        beside.setdefault("thesis", []).extend(terms["ours"])
        dirs = sim_dirs(paths.sims(setting, SPLIT))
        configured = [own_sums(t) for t in terms["ours"]]
        for part in PARTS:  # its other choice: the thesis's, or for a part where ours is the thesis's, ours'
            p = copy.deepcopy(params)
            p["evaluate"][part] = next(c for c in PARTS[part] if c != params["evaluate"][part])
            merged = Score(int(params["buffer"]["future"]))
            for i, scores in enumerate(parallel_map(beside_configured, [(d, params, p, setting) for d in dirs],
                                                    params["parallel"], f"ablation {setting} {part}", progress=False)):
                if own_sums(scores["ours"].terms()) != configured[i]:
                    raise RuntimeError(f"ablation {setting} {part}: ours as configured scored beside it is not its own "
                                       f"run's ({dirs[i]})")  # what scoring beside another must never change
                merged.merge(scores["switched"])
                pooled.setdefault(part, []).append(scores["switched"].terms())
                beside.setdefault(part, []).append(scores["ours"].terms())
            out[setting][part] = {**row(merged.metrics(mm)), "value": p["evaluate"][part]}
    return {"settings": out, "parts": list(PARTS), "paired": paired(pooled, "ours", params, "ablation", beside)}


def module_constant(params: dict, settings, module: str, name: str, values, row) -> dict:
    """Ours on the val windows (farneback) with each value of a module constant (set in this process, where the
    simulations are scored: one worker): {"settings": {setting: {value: row(ours' metrics)}}, "paired": each value
    against the configured one (`paired`)}."""
    return module_variants(params, settings, module, {str(v): {name: v} for v in values}, name, row)


def module_variants(params: dict, settings, module: str, variants: dict, name: str, row) -> dict:
    """`module_constant` for variants that each set several of a module's constants ({label: {constant: value}}),
    the configured one the variant that sets them as they are (none of them: "configured"); `name` seeds the
    bootstrap."""
    import importlib

    import stages.evaluate
    from stages.evaluate import evaluate_split

    mod = importlib.import_module(module)
    names = {n for assigned in variants.values() for n in assigned}
    chosen = {n: getattr(mod, n) for n in names}
    configured = next((label for label, assigned in variants.items() if {**chosen, **assigned} == chosen),
                      "configured")
    out, pooled = {}, {}
    p = copy.deepcopy(params)
    p["parallel"]["n_jobs"] = 1
    try:
        for label, assigned in variants.items():
            for n in names:
                setattr(mod, n, assigned.get(n, chosen[n]))
            stages.evaluate._DEANIMATORS.clear()  # a Replay holds SLIDING_BAND
            for setting in settings:
                scores, _, mm, terms = evaluate_split(p, setting, "farneback", MAIN_INPUT, SPLIT, progress=False,
                                                      estimators=OURS)
                out.setdefault(setting, {})[label] = row(scores["ours"].metrics(mm))
                pooled.setdefault(label, []).extend(terms["ours"])
    finally:
        for n, v in chosen.items():
            setattr(mod, n, v)
        stages.evaluate._DEANIMATORS.clear()
    return {"settings": out, "paired": paired(pooled, configured, params, name)}


def _steps(m: dict) -> dict:
    return {"position_1": m["position_error"]["1"]["mean"], "velocity_1": m["velocity_error"]["1"]["mean"],
            "position_20": m["position_error"]["20"]["mean"]}


def _spin_and_steps(m: dict) -> dict:
    return {"spin_error": m["spin_error"]["mean"], "spin_error_vertical": m["spin_error_vertical"]["mean"], **_steps(m)}


def sliding_band(params: dict, settings, bands=(1.0, 1.25, 1.5, 2.0)) -> dict:
    """Ours with each `pipeline.motion.SLIDING_BAND`: the position error at steps 1 and 20 and the velocity error
    at step 1, each setting."""
    return module_constant(params, settings, "pipeline.motion", "SLIDING_BAND", bands, _steps)


def accel_sd(params: dict, settings, values=(0.05, 0.075, 0.1, 0.15)) -> dict:
    """Ours with each `pipeline.evidence.ACCEL_SD` (the noise the evidence expects of a second difference of
    our centres) and the configured one: the label accuracy and the position errors, each setting."""
    from pipeline.evidence import ACCEL_SD

    return module_constant(params, settings, "pipeline.evidence", "ACCEL_SD", sorted({*values, ACCEL_SD}),
                           lambda m: {"label_accuracy": m["label_accuracy"], **_steps(m)})


def bounce_frames(params: dict, settings, values=(0, 2, 3, 4, 5, 6)) -> dict:
    """Ours with each `pipeline.deanimate.BOUNCE_FRAMES` (0: no bounce before the buffer fitted): the position
    error at steps 1 and 20 and the velocity error at step 1, each setting."""
    return module_constant(params, settings, "pipeline.deanimate", "BOUNCE_FRAMES", values, _steps)


def bounce_iterations(params: dict, settings, values=(0, 3, 6, 10)) -> dict:
    """Ours with each `pipeline.deanimate.BOUNCE_ITERATIONS` (0: the better of the two guesses, not fitted)."""
    return module_constant(params, settings, "pipeline.deanimate", "BOUNCE_ITERATIONS", values, _steps)


def spin_braking(params: dict, settings) -> dict:
    """Ours with each `pipeline.deanimate.SPIN_BRAKING` (the launch spin braked by the rolling friction's
    expectation under the labels' posterior, by the likeliest label's, or not at all): the spin error at t+q and
    the position errors, each setting."""
    from pipeline.deanimate import BRAKINGS

    return module_constant(params, settings, "pipeline.deanimate", "SPIN_BRAKING", BRAKINGS, _spin_and_steps)


def through(params: dict, settings) -> dict:
    """Ours with each `pipeline.deanimate.THROUGH` (what a sphere that collided a frame before the last takes
    of the fit through that collision): the spin error at t+q and the position errors, each setting."""
    from pipeline.deanimate import THROUGHS

    return module_constant(params, settings, "pipeline.deanimate", "THROUGH", THROUGHS, _spin_and_steps)


def replay_start(params: dict, settings) -> dict:
    """Ours with each `pipeline.deanimate.REPLAY_START` (the replay through a collision in the last frame from the
    mean velocity over the frame before, or from it less friction's half frame): the spin error at t+q and the
    position errors, each setting."""
    from pipeline.deanimate import REPLAY_STARTS

    return module_constant(params, settings, "pipeline.deanimate", "REPLAY_START", REPLAY_STARTS, _spin_and_steps)


def wall_spin(params: dict, settings) -> dict:
    """Ours with each `pipeline.deanimate.WALL_SPIN` (the spin about the vertical that a wall left more than
    BOUNCE_FRAMES frames before gives, played in PyBullet, or none): the spin error at t+q and the position
    errors, each setting."""
    from pipeline.deanimate import WALL_SPINS

    return module_constant(params, settings, "pipeline.deanimate", "WALL_SPIN", WALL_SPINS, _spin_and_steps)


def wall_or_collision(params: dict, settings) -> dict:
    """Ours with each `pipeline.deanimate.WALL_OR_COLLISION` (a collision in the buffer that the one-frame replay
    does not carry: also fitted as a bounce off a wall, the fit that lands nearer taken, or as a collision alone):
    the spin error at t+q and the position errors, each setting."""
    from pipeline.deanimate import WALL_OR_COLLISIONS

    return module_constant(params, settings, "pipeline.deanimate", "WALL_OR_COLLISION", WALL_OR_COLLISIONS,
                           _spin_and_steps)


def early_bounce(params: dict, settings) -> dict:
    """Ours with each `pipeline.deanimate.EARLY_BOUNCE` (a wall bounce so soon after the launch that playing it
    would start before the launch: not played, or played from the launch): the spin errors at t+q and the
    position errors, each setting."""
    from pipeline.deanimate import EARLY_BOUNCES

    return module_constant(params, settings, "pipeline.deanimate", "EARLY_BOUNCE", EARLY_BOUNCES, _spin_and_steps)


def launch_velocity(params: dict, settings) -> dict:
    """Ours with each `pipeline.deanimate.LAUNCH_VELOCITY` (the velocity at t+q of a sphere that slid inside the
    last two frames since its launch: the launch's where it starts rolling there, also where it slides on, or the
    buffer quadratic's): the spin error at t+q and the position errors, each setting."""
    from pipeline.deanimate import LAUNCH_VELOCITIES

    return module_constant(params, settings, "pipeline.deanimate", "LAUNCH_VELOCITY", LAUNCH_VELOCITIES,
                           _spin_and_steps)


def bounce_spin(params: dict, settings) -> dict:
    """Ours with each `pipeline.deanimate.BOUNCE_SPIN` (the spin about the vertical before a wall bounce in the
    buffer's last frame: fitted to where the sphere lands along the wall, or the launch's): the spin errors at
    t+q and the position errors, each setting."""
    from pipeline.deanimate import BOUNCE_SPINS

    return module_constant(params, settings, "pipeline.deanimate", "BOUNCE_SPIN", BOUNCE_SPINS, _spin_and_steps)


def replay_fit(params: dict, settings) -> dict:
    """Ours with each `pipeline.deanimate.REPLAY_FIT` (the velocity that the one-frame replay through a collision in
    the last frame starts from: fitted to land on the centre seen at t+q, or the buffer's as it is): the spin
    errors at t+q and the position errors, each setting."""
    from pipeline.deanimate import REPLAY_FITS

    return module_constant(params, settings, "pipeline.deanimate", "REPLAY_FIT", REPLAY_FITS, _spin_and_steps)


def replay_height(params: dict, settings) -> dict:
    """Ours with each `pipeline.deanimate.REPLAY_HEIGHT` (the height at t+q of a sphere whose velocity a replay
    gives: the replay's, or on the floor): the spin errors at t+q and the position errors, each setting."""
    from pipeline.deanimate import REPLAY_HEIGHTS

    return module_constant(params, settings, "pipeline.deanimate", "REPLAY_HEIGHT", REPLAY_HEIGHTS, _spin_and_steps)


# The alternatives of `pipeline.deanimate` that each lowered the val step-1 error (the interval below zero, or
# nearly) while the rule kept the configured value, their step-20 intervals holding zero: measured together.
STEP1_ALTERNATIVES = {"LAUNCH_VELOCITY": "rolled", "BOUNCE_SPIN": "fitted", "REPLAY_FIT": "fitted",
                      "REPLAY_HEIGHT": "replay"}


def step1_together(params: dict, settings) -> dict:
    """Ours with every STEP1_ALTERNATIVES value set at once ("together") against the configured values: the spin
    errors at t+q and the position errors, each setting."""
    return module_variants(params, settings, "pipeline.deanimate", {"configured": {}, "together": STEP1_ALTERNATIVES},
                           "step1_together", _spin_and_steps)


def wall_iterations(params: dict, settings, values=(0, 1, 2, 3)) -> dict:
    """Ours with each `pipeline.deanimate.WALL_ITERATIONS` (0: the velocity before the bounce as restitution says,
    not rescaled to the one seen): the spin error at t+q and the position errors, each setting."""
    return module_constant(params, settings, "pipeline.deanimate", "WALL_ITERATIONS", values, _spin_and_steps)


def launch_share(params: dict, settings, values=(0.0, 0.25, 0.5, 0.75, 0.9, 1.0)) -> dict:
    """Ours with each `pipeline.evidence.LAUNCH_SHARE` (0: the launch not read) and the configured one: the
    label accuracy and the position errors, each setting."""
    from pipeline.evidence import LAUNCH_SHARE

    return module_constant(params, settings, "pipeline.evidence", "LAUNCH_SHARE", sorted({*values, LAUNCH_SHARE}),
                           lambda m: {"label_accuracy": m["label_accuracy"], **_steps(m)})


def spynet_variants(params: dict) -> dict:
    """The SpyNet trainings `spynet_runs` compares: as configured, a quarter, half and twice the iterations at
    every level, twice the scale at a quarter of the iterations (a pair's training costs ~4x there), the
    previous default's iterations (as many at the coarse levels, which learn nothing, as at the fine ones;
    in proportion on another profile) and the other learning-rate schedule."""
    from pipeline.spynet import SCHEDULES

    tr = params["flow"]["spynet"]["train"]
    its = [int(i) for i in tr["iterations"]]
    out = {"as configured": {}}
    out.update({f"iterations x{k:g}": {"iterations": [max(1, round(k * i)) for i in its]} for k in (0.25, 0.5, 2)})
    out["scale x2, iterations x0.25"] = {"scale": 2 * float(params["flow"]["spynet"]["scale"]),
                                         **out["iterations x0.25"]}
    # The previous default: 1600 x3, 1200 x3 where the default profile now trains 4000 in all; on another profile
    # (smoke's 14 iterations in all) in proportion, so that it measures the split there, not 600 times the training.
    k = sum(its) / 4000
    coarse, fine = max(1, round(1600 * k)), max(1, round(1200 * k))
    out[f"iterations {coarse} x3, {fine} x3, schedule constant (the default until 2026-12"
        + ("" if k == 1 else f", x{k:.3g} as this profile's iterations") + ")"] = {
        "iterations": [coarse] * 3 + [fine] * 3, "schedule": "constant"}
    other = next(s for s in SCHEDULES if s != tr["schedule"])
    out[f"schedule {other}"] = {"schedule": other}
    return out


# `--only`: each returns its entry of choices.json but the commit: {"settings": {setting: ...}}, and where it has
# them the paired intervals against the configured value ("paired")
ONLY = {"calibrate": calibration, "spin": spin_choice, "ablation": ablation, "sliding_band": sliding_band,
        "accel_sd": accel_sd, "bounce_frames": bounce_frames, "bounce_iterations": bounce_iterations,
        "spin_braking": spin_braking, "through": through,
        "replay_start": replay_start, "launch_share": launch_share, "wall_spin": wall_spin,
        "wall_iterations": wall_iterations, "wall_or_collision": wall_or_collision, "early_bounce": early_bounce,
        "launch_velocity": launch_velocity, "bounce_spin": bounce_spin, "replay_fit": replay_fit,
        "replay_height": replay_height, "step1_together": step1_together,
        "spynet": lambda params, settings: {"settings": spynet_runs(params, settings, spynet_variants(params))},
        "spynet_floor": lambda params, settings: {"settings": spynet_floor(params, settings)},
        "spynet_levels": lambda params, settings: {"settings": spynet_levels(params, settings)}}


def commit() -> str:
    """The checkout measured: its commit, `-dirty` where the working tree differs from it (a change measured
    before it is committed)."""
    return subprocess.run(["git", "describe", "--always", "--dirty", "--abbrev=7"], capture_output=True,
                          text=True).stdout.strip()


def main() -> None:
    import argparse

    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--only", choices=sorted(ONLY), help="measure this one choice again, keep the rest")
    only = parser.parse_args().only
    if only:  # one key of the committed file, with the commit it was measured at
        result = json.loads(OUT.read_text())
        result[only] = {"commit": commit(), **ONLY[only](PARAMS, PARAMS["grid"]["settings"])}
        write_text(OUT, json.dumps(result, indent=2) + "\n")
        print(f"wrote {OUT}")
        return
    params = PARAMS
    settings = params["grid"]["settings"]
    weak = [s for s in ("friction", "mass_friction") if s in settings]
    its = int(params["train"]["iterations"])
    curve = {f"iterations {n}": {"iterations": n} for n in (its // 2, 2 * its, 4 * its)}
    curve.update({f"train sims {n}": {"train_sims": n} for n in (12, 24)})
    curve[f"size {int(params['train']['crop'])} (no resize)"] = {"size": int(params["train"]["crop"])}
    curve["full frame"] = {"crop": 0}  # the input buffer_flow-fullframe: the whole frame resized, no crop
    result = {
        "commit": commit(),
        "split": SPLIT,
        "farneback_scale": farneback_scales(params, settings, (0.25, 1.0)),  # 0.5: the flow stage's own val EPE
        "evidence": appearance_and_motion(params, settings),
        "detector_inputs": detector_inputs(params, settings, ["farneback"]),
        # the default regime's val accuracy is the train stage's (dvclive/.../metrics.json: the same run)
        "cnn": cnn_runs(params, settings, "farneback", {"no augmentation": {"augment": False},
                                                       "lr 0.1 (the thesis's)": {"lr": 0.1}}),
        "learning_curve": cnn_runs(params, weak, "farneback", curve),
        **{key: {"commit": commit(), **measure(params, settings)} for key, measure in ONLY.items()},
    }
    write_text(OUT, json.dumps(result, indent=2) + "\n")
    print(f"wrote {OUT}")


if __name__ == "__main__":
    main()
