"""The report: the thesis's Tables 5.1-5.6 with our numbers beside the published ones, and figures.

Everything is read from metrics/ (what evaluate, proposals and flow wrote) and from
reference/thesis_results.json (the published numbers, copied as data).
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parents[1]
THESIS = ROOT / "reference" / "thesis_results.json"
STEPS = ("1", "5", "10", "20")
INPUT_KINDS = ("buffer_flow", "flow", "buffer")
ESTIMATORS = ("ours", "thesis")  # = pipeline.deanimate.ESTIMATORS, without importing torch


def fmt(x, digits=4) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def load_json(path: Path) -> dict | None:
    return json.loads(path.read_text()) if path.is_file() else None


class Results:
    """metrics/<setting>/<flow>/<input>/<estimator>.json and friends, by key."""

    def __init__(self, root: Path):
        self.root = Path(root)

    def eval(self, setting, flow, kind="buffer_flow", estimator="ours") -> dict | None:
        return load_json(self.root / setting / flow / kind / f"{estimator}.json")

    def proposals(self, setting, flow) -> dict | None:
        return load_json(self.root / "proposals" / setting / f"{flow}.json")

    def flow(self, setting, flow) -> dict | None:
        return load_json(self.root / "flow" / setting / f"{flow}.json")

    def steps(self, setting, flow, kind="buffer_flow", estimator="ours") -> list[dict]:
        import csv
        path = self.root / setting / flow / kind / f"{estimator}_steps.csv"
        if not path.is_file():
            return []
        with open(path) as fh:
            return [{k: float(v) if v not in ("", "None") else np.nan for k, v in row.items()} for row in csv.DictReader(fh)]


def table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def markdown(params: dict, res: Results) -> str:
    thesis = json.loads(THESIS.read_text())
    settings, flows = params["grid"]["settings"], params["grid"]["flows"]
    estimators = ESTIMATORS
    f0 = flows[0]
    out = ["# Results", "",
           f"Profile sizes: {params['generate']['sims']} simulations per split, "
           f"{params['camera']['width']}x{params['camera']['height']} px, {params['generate']['num_balls']} spheres, "
           f"q = {params['buffer']['q']}, {params['flow']['windows']['test']} test windows per simulation drawn "
           f"uniformly from all valid starts. `ours` and `thesis` are two estimators run side by side on the same "
           f"data with the same CNN; `published` is the thesis's own number (another draw of simulations, a GPU).",
           "", "Regenerate with `dvc repro` (this file is the `report` stage's output).", ""]

    out += ["## Object proposals (Table 5.1)", "",
            "Detection at t+q; a true positive is a ground-truth circle whose best IoU > 0.8 is with a proposal "
            "not already matched. Accuracy = TP / (TP + FP + FN).", ""]
    rows = []
    for s in settings:
        for est in estimators:
            m = res.eval(s, f0, estimator=est)
            if m:
                d = m["detection"]
                rows.append([s, est, *(fmt(d[k]) for k in ("accuracy", "recall", "precision", "f1", "miou"))])
        p = thesis["detection"].get(s)
        if p:
            rows.append([s, "published", *(fmt(p[k]) for k in ("accuracy", "recall", "precision", "f1", "miou"))])
    out += [table(["setting", "estimator", "accuracy", "recall", "precision", "F1", "mIoU"], rows), ""]

    rows = []
    for s in settings:
        for flow in flows:
            pm = res.proposals(s, flow)
            if not pm:
                continue
            for det in ("ours", "thesis"):
                d = pm[det]
                rows.append([s, flow, det, fmt(d["centre_error_px"]["mean"], 3), fmt(d["radius_error_px"]["mean"], 3),
                             fmt(d["velocity_l1"]["ours"]["mean"], 3), fmt(d["velocity_l1"]["ours"]["median"], 3),
                             fmt(d["velocity_l1"]["flow"]["mean"], 3), fmt(d["velocity_l1"]["flow"]["median"], 3)])
    out += ["Proposal quality at t+q over the matched proposals (pixels; velocity in pixels per frame, L1 against "
            "the true instantaneous velocity): our velocity estimator and the thesis's flow-at-centre one, for each "
            "detector.", "",
            table(["setting", "flow", "detector", "centre err", "radius err", "v ours mean", "v ours median",
                   "v flow mean", "v flow median"], rows), ""]

    out += ["## Reconstruction pixel MSE at t+q (Table 5.2)", ""]
    rows = []
    for s in settings:
        rows.append([s, *(fmt((res.eval(s, f0, estimator=e) or {}).get("recon_mse")) for e in estimators),
                     fmt(thesis["recon_mse"].get(s))])
    out += [table(["setting", *estimators, "published"], rows), ""]

    out += ["## Inference time and label accuracy (Table 5.3)", "",
            "Time per prediction (flow + detection + CNN + physics, no rendering) on this machine's CPU; the thesis "
            "timed a GTX 1060.", ""]
    rows = []
    for s in settings:
        for flow in flows:
            pub = thesis["time_label"].get(s, {}).get(flow, {})
            cells = [s, flow]
            for e in estimators:
                m = res.eval(s, flow, estimator=e)
                cells += [f"{fmt(m['inference_s']['mean'])} ± {fmt(m['inference_s']['sd'])}" if m else "—",
                          fmt(m["label_accuracy"]) if m else "—"]
                if e == "ours":
                    cells.append(fmt(m["label_accuracy_cnn"]) if m else "—")
            cells += [f"{fmt(pub.get('time'))} ± {fmt(pub.get('time_sd'))}", fmt(pub.get("label_accuracy"))]
            rows.append(cells)
    head = ["setting", "flow"] + [h for e in estimators
                                  for h in (f"time (s) {e}", f"label acc {e}", *(["CNN alone"] if e == "ours" else []))]
    out += ["`label acc ours` weighs the CNN's probabilities by how well each label's rolling friction, radius and "
            "colour explain the motion of the sphere's buffer centres, its circle and its colour; `CNN alone` is the CNN's own label on the same proposals; "
            "the thesis's estimator takes the CNN's label.", "",
            table(head + ["published time", "published label acc"], rows), ""]

    rows = []
    for s in settings:
        for flow in flows:
            m = res.eval(s, flow)
            if m:
                b = m["inference_s"]["breakdown"]
                rows.append([s, flow, *(f"{1e3 * b[k]:.1f}" for k in ("flow", "detection", "cnn", "physics"))])
    out += ["Breakdown of our time per prediction (ms):", "",
            table(["setting", "flow", "flow", "detection", "CNN", "physics"], rows), ""]

    out += ["## Position and velocity error at future steps (Tables 5.4 and 5.5)", "",
            "Mean L1 in pixels (position) and pixels per frame (velocity) over matched spheres, "
            "± the standard deviation over spheres.", ""]
    rows = []
    for s in settings:
        for flow in flows:
            pub = thesis["errors"].get(s, {}).get(flow)
            for e in estimators:
                m = res.eval(s, flow, estimator=e)
                if m:
                    rows.append([s, flow, e, *(f"{fmt(m['position_error'][k]['mean'], 2)} ± {fmt(m['position_error'][k]['sd'], 2)}" for k in STEPS),
                                 *(f"{fmt(m['velocity_error'][k]['mean'], 2)} ± {fmt(m['velocity_error'][k]['sd'], 2)}" for k in STEPS)])
            if pub:
                rows.append([s, flow, "published", *(fmt(v, 2) for v in pub["position"]), *(fmt(v, 2) for v in pub["velocity"])])
    out += [table(["setting", "flow", "estimator", *(f"pos {k}" for k in STEPS), *(f"vel {k}" for k in STEPS)], rows), ""]

    m0 = res.eval(settings[0], f0)
    if m0:
        mm = m0["mm_per_px"]
        rows = []
        for s in settings:
            for flow in flows:
                for e in estimators:
                    m = res.eval(s, flow, estimator=e)
                    if m:
                        rows.append([s, flow, e, *(fmt(m["position_error"][k]["mean"] * mm, 1) for k in STEPS)])
        out += [f"The same position errors in millimetres ({mm:.3f} mm per pixel at floor level):", "",
                table(["setting", "flow", "estimator", *(f"pos {k} (mm)" for k in STEPS)], rows), ""]

        rows = []
        for s in settings:
            m = res.eval(s, f0)
            if not m:
                continue
            for name, ref in m["reference"].items():
                rows.append([s, name, *(fmt(ref["position_error"][k]["mean"], 3) if ref["position_error"][k] else "—" for k in STEPS)])
            rows.append([s, f"ours ({f0})", *(fmt(m["position_error"][k]["mean"], 3) for k in STEPS)])
        out += ["Reference rollouts isolating the error sources (position error in pixels): from the exact true "
                "state (the physics round trip), from the true linear state with the rolling spin, from the true "
                "state with our estimator's labels (`gt_state_cnn_labels`), and ours.", "",
                table(["setting", "start state", *(f"pos {k}" for k in STEPS)], rows), ""]

    ab, var = params["grid"]["ablation"], params["grid"]["variants"]
    out += ["## Input ablation (Table 5.6)", ""]
    rows = []
    for s in ab["settings"]:
        cells = [(flow, kind) for flow in flows for kind in ("buffer_flow", *ab["inputs"])]
        cells += [(flow, kind) for flow in var["flows"] for kind in var["inputs"] if kind in INPUT_KINDS]
        for flow, kind in cells:
            key = "buffer" if kind == "buffer" else f"{flow}/{kind}"
            pub = thesis["input_ablation_friction"].get(key, {}) if s == "friction" else {}
            for e in estimators:
                m = res.eval(s, flow, kind, e)
                if m:
                    rows.append([s, flow, kind, e, f"{fmt(m['inference_s']['mean'])} ± {fmt(m['inference_s']['sd'])}",
                                 fmt(m["label_accuracy"]), fmt(m["label_accuracy_cnn"]),
                                 fmt(pub.get("label_accuracy"))])
    out += [table(["setting", "flow", "CNN input", "estimator", "time (s)", "label acc", "CNN alone",
                   "published label acc"], rows), ""]

    rows = []
    for s in var["settings"]:
        for flow in var["flows"]:
            for kind in var["inputs"]:
                base = kind.removesuffix("-fullframe")
                if base == kind:
                    continue
                crop, full = res.eval(s, flow, base), res.eval(s, flow, kind)
                if crop and full:
                    for what, key in (("CNN alone", "label_accuracy_cnn"), ("our estimator", "label_accuracy")):
                        rows.append([s, flow, base, what, fmt(crop[key]), fmt(full[key]), fmt(crop[key] - full[key])])
    tr = params["train"]
    out += ["## What cropping costs", "",
            f"The CPU profile feeds the CNN a {tr['crop']}-pixel crop around the proposal's q centres resized to "
            f"{tr['size']} px; the thesis fed full frames. Same network, same training budget, the full frame "
            f"resized to {tr['size']} px instead (label accuracy on our proposals):", "",
            table(["setting", "flow", "input", "labels", "crop", "full frame", "crop - full"], rows), ""]

    out += ["## Optical flow end-point error", "",
            "Test split, against ground-truth flow (a sphere's pixels move with its projected centre; background 0), "
            "forward and backward pairs of the buffer windows. Farnebäck runs on frames resized by "
            f"{params['flow']['farneback']['scale']}, SpyNet by {params['flow']['spynet']['scale']} (the thesis: full "
            "size).", ""]
    rows = []
    for s in settings:
        for flow in flows:
            m = res.flow(s, flow)
            if m:
                rows.append([s, flow, fmt(m["flow_epe"]["mask"], 3), fmt(m["flow_epe"]["frame"], 3),
                             f"{m['ms_per_pair']:.1f}", f"{m['npz_kb_per_sim']:.0f}"])
    out += [table(["setting", "flow", "EPE in masks (px)", "EPE over frame (px)", "ms per pair", "npz kB per sim"], rows), ""]
    return "\n".join(out)


def evaluated(params: dict) -> list[tuple[str, str, str]]:
    """Every (setting, flow, input) the grid evaluates."""
    g = params["grid"]
    cells = [(s, f, "buffer_flow") for s in g["settings"] for f in g["flows"]]
    for part in (g["ablation"], g["variants"]):
        cells += [(s, f, k) for s in part["settings"] for f in part["flows"] for k in part["inputs"]]
    return cells


def worse_than_baseline(params: dict, res: Results) -> list[str]:
    """Where our estimator does worse than the thesis's, run side by side on the same windows."""
    notes = []
    for s, flow, kind in evaluated(params):
        ours, base = res.eval(s, flow, kind, "ours"), res.eval(s, flow, kind, "thesis")
        if not ours or not base:
            continue
        name = f"{s}/{flow}/{kind}"
        higher_better = [("detection F1", ours["detection"]["f1"], base["detection"]["f1"]),
                         ("label accuracy", ours["label_accuracy"], base["label_accuracy"])]
        lower_better = [("reconstruction MSE", ours["recon_mse"], base["recon_mse"]),
                        ("time per prediction (s)", ours["inference_s"]["mean"], base["inference_s"]["mean"])]
        for k in STEPS:
            for what, key in (("position", "position_error"), ("velocity", "velocity_error")):
                if ours[key][k] and base[key][k]:  # None: no matched sphere reached that step
                    lower_better.append((f"{what} error at step {k}", ours[key][k]["mean"], base[key][k]["mean"]))
        notes += [f"{name}: {what} {a:.4f} against {b:.4f}" for what, a, b in higher_better if a < b]
        notes += [f"{name}: {what} {a:.4f} against {b:.4f}" for what, a, b in lower_better if a > b]
    return notes


def worse_than_thesis(params: dict, res: Results) -> list[str]:
    """Rows where our estimator is worse than the published number."""
    thesis = json.loads(THESIS.read_text())
    notes = []
    for s in params["grid"]["settings"]:
        for flow in params["grid"]["flows"]:
            m = res.eval(s, flow)
            pub = thesis["errors"].get(s, {}).get(flow)
            if not m or not pub:
                continue
            for i, k in enumerate(STEPS):
                for what, key in (("position", "position_error"), ("velocity", "velocity_error")):
                    ours = m[key][k]["mean"]
                    if ours > pub[what][i]:
                        notes.append(f"{s}/{flow}: {what} error at step {k} is {ours:.2f} against {pub[what][i]:.2f} published")
            lab = thesis["time_label"][s][flow]["label_accuracy"]
            if m["label_accuracy"] < lab:
                notes.append(f"{s}/{flow}: label accuracy {m['label_accuracy']:.4f} against {lab:.4f} published")
        pub_d = thesis["detection"].get(s)
        m = res.eval(s, params["grid"]["flows"][0])
        if m and pub_d and m["detection"]["f1"] < pub_d["f1"]:
            notes.append(f"{s}: detection F1 {m['detection']['f1']:.4f} against {pub_d['f1']:.4f} published")
    return notes


def error_figure(params: dict, res: Results, key: str, ylabel: str, path: Path) -> None:
    """Figs 5.1 / 5.2: error vs future step, SD bars, one panel per setting, a line per flow and estimator."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    settings = params["grid"]["settings"]
    fig, axes = plt.subplots(1, len(settings), figsize=(4 * len(settings), 3.4), sharey=True, squeeze=False)
    for ax, s in zip(axes[0], settings):
        for flow in params["grid"]["flows"]:
            for e in ESTIMATORS:
                rows = res.steps(s, flow, estimator=e)
                if not rows:
                    continue
                step = [r["step"] for r in rows]
                ax.errorbar(step, [r[f"{key}_error"] for r in rows], yerr=[r[f"{key}_sd"] for r in rows],
                            capsize=2, elinewidth=0.6, linestyle="-" if e == "ours" else "--", label=f"{flow} {e}")
        ax.set_title(s)
        ax.set_xlabel("future step")
        ax.grid(alpha=0.3)
    axes[0][0].set_ylabel(ylabel)
    axes[0][-1].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def showcase(params: dict, setting: str, deanimator_for, num_balls: int = 7, start: int = 4):
    """A fresh n-sphere test scene de-animated by our method: (actual frames, predicted frames) t+q .. t+q+future."""
    import copy

    from pipeline.generate import simulate

    p = copy.deepcopy(params)
    p["generate"]["num_balls"] = num_balls
    info, states, frames, masks = simulate(p, setting, "showcase", 0)
    q, future = int(params["buffer"]["q"]), int(params["buffer"]["future"])
    deanimator = deanimator_for(info)
    pred = deanimator.predict([frames[start + 1 + i] for i in range(q)], future)
    rendered = deanimator.render(pred, list(range(future + 1)))
    last = start + q
    return [frames[last + k] for k in range(future + 1)], [rendered[k] for k in range(future + 1)]


def qualitative_figure(panels: dict, steps, path: Path) -> None:
    """Fig 5.3: actual vs predicted frames at the given future steps, two rows per setting."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2 * len(panels), len(steps), figsize=(2.2 * len(steps), 2.3 * 2 * len(panels)), squeeze=False)
    for r, (setting, (actual, predicted)) in enumerate(panels.items()):
        for c, k in enumerate(steps):
            for row, images, name in ((2 * r, actual, "actual"), (2 * r + 1, predicted, "predicted")):
                ax = axes[row][c]
                ax.imshow(images[k])
                ax.set_xticks([])
                ax.set_yticks([])
                if c == 0:
                    ax.set_ylabel(f"{setting}\n{name}", fontsize=8)
                if row == 0:
                    ax.set_title(f"t+q+{k}", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)


def animation(actual, predicted, path: Path, fps: int) -> None:
    """Actual | predicted side by side, one frame per future step, as an animated GIF."""
    from PIL import Image

    frames = [Image.fromarray(np.hstack([a, np.full((a.shape[0], 4, 3), 0, np.uint8), b])) for a, b in zip(actual, predicted)]
    frames[0].save(path, save_all=True, append_images=frames[1:], duration=int(1000 / fps), loop=0)
