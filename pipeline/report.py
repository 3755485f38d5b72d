"""The report: the thesis's Tables 5.1-5.6 with our numbers beside the published ones, and figures.

Formatting only: the numbers come from `res` (what evaluate, proposals and flow wrote: `eval`, `proposals`,
`flow`, `steps`, read by the report stage) and `published` (the thesis's own numbers).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.cnn_inputs import FULL_FRAME, INPUTS, MAIN_INPUT
from pipeline.deanimate import ESTIMATORS
from pipeline.evaluation import REPORT_STEPS

STEPS = tuple(str(k) for k in REPORT_STEPS)  # the keys of the metrics files


def fmt(x, digits=4) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def mean_pm_sd(m: dict) -> str:
    return f"{fmt(m['mean'], 2)} ± {fmt(m['sd'], 2)}"


def table(header: list[str], rows: list[list]) -> str:
    lines = ["| " + " | ".join(header) + " |", "| " + " | ".join("---" for _ in header) + " |"]
    lines += ["| " + " | ".join(str(c) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def per_cell(params: dict, read, row) -> list[list]:
    """row(setting, flow, m) for every setting and flow of the grid whose read(setting, flow) found results m."""
    return [row(s, flow, m) for s in params["grid"]["settings"] for flow in params["grid"]["flows"]
            if (m := read(s, flow))]


def header(params: dict, res, published: dict) -> list[str]:
    return ["# Results", "",
            f"Profile sizes: {params['generate']['sims']} simulations per split, "
            f"{params['camera']['width']}x{params['camera']['height']} px, {params['generate']['num_balls']} spheres, "
            f"q = {params['buffer']['q']}, {params['flow']['windows']['test']} test windows per simulation drawn "
            f"uniformly from all valid starts. `ours` and `thesis` are two estimators run side by side on the same "
            f"data with the same CNN; `published` is the thesis's own number (another draw of simulations, a GPU).",
            "", "Regenerate with `dvc repro` (this file is the `report` stage's output).", ""]


def detection_table(params: dict, res, published: dict) -> list[str]:
    """Table 5.1."""
    f0 = params["grid"]["flows"][0]
    out = ["## Object proposals (Table 5.1)", "",
           "Detection at t+q; a true positive is a ground-truth circle whose best IoU > 0.8 is with a proposal "
           "not already matched. Accuracy = TP / (TP + FP + FN).", ""]
    rows = []
    for s in params["grid"]["settings"]:
        for est in ESTIMATORS:
            m = res.eval(s, f0, estimator=est)
            if m:
                d = m["detection"]
                rows.append([s, est, *(fmt(d[k]) for k in ("accuracy", "recall", "precision", "f1", "miou"))])
        p = published["detection"].get(s)
        if p:
            rows.append([s, "published", *(fmt(p[k]) for k in ("accuracy", "recall", "precision", "f1", "miou"))])
    return out + [table(["setting", "estimator", "accuracy", "recall", "precision", "F1", "mIoU"], rows), ""]


def proposal_table(params: dict, res, published: dict) -> list[str]:
    rows = []
    for s in params["grid"]["settings"]:
        for flow in params["grid"]["flows"]:
            pm = res.proposals(s, flow)
            if not pm:
                continue
            for det in ("ours", "thesis"):
                d = pm[det]
                rows.append([s, flow, det, fmt(d["centre_error_px"]["mean"], 3), fmt(d["radius_error_px"]["mean"], 3),
                             fmt(d["velocity_l1"]["ours"]["mean"], 3), fmt(d["velocity_l1"]["ours"]["median"], 3),
                             fmt(d["velocity_l1"]["flow"]["mean"], 3), fmt(d["velocity_l1"]["flow"]["median"], 3)])
    return ["Proposal quality at t+q over the matched proposals (pixels; velocity in pixels per frame, L1 against "
            "the true instantaneous velocity): our velocity estimator and the thesis's flow-at-centre one, for each "
            "detector.", "",
            table(["setting", "flow", "detector", "centre err", "radius err", "v ours mean", "v ours median",
                   "v flow mean", "v flow median"], rows), ""]


def reconstruction_table(params: dict, res, published: dict) -> list[str]:
    """Table 5.2."""
    f0 = params["grid"]["flows"][0]
    rows = []
    for s in params["grid"]["settings"]:
        rows.append([s, *(fmt((res.eval(s, f0, estimator=e) or {}).get("recon_mse")) for e in ESTIMATORS),
                     fmt(published["recon_mse"].get(s))])
    return ["## Reconstruction pixel MSE at t+q (Table 5.2)", "", table(["setting", *ESTIMATORS, "published"], rows), ""]


def time_label_table(params: dict, res, published: dict) -> list[str]:
    """Table 5.3."""
    rows = []
    for s in params["grid"]["settings"]:
        for flow in params["grid"]["flows"]:
            pub = published["time_label"].get(s, {}).get(flow, {})
            cells = [s, flow]
            for e in ESTIMATORS:
                m = res.eval(s, flow, estimator=e)
                cells += [f"{fmt(m['inference_s']['mean'])} ± {fmt(m['inference_s']['sd'])}" if m else "—",
                          fmt(m["label_accuracy"]) if m else "—"]
                if e == "ours":
                    cells.append(fmt(m["label_accuracy_cnn"]) if m else "—")
            cells += [f"{fmt(pub.get('time'))} ± {fmt(pub.get('time_sd'))}", fmt(pub.get("label_accuracy"))]
            rows.append(cells)
    head = ["setting", "flow"] + [h for e in ESTIMATORS
                                  for h in (f"time (s) {e}", f"label acc {e}", *(["CNN alone"] if e == "ours" else []))]
    return ["## Inference time and label accuracy (Table 5.3)", "",
            "Time per prediction (flow + detection + CNN + physics, no rendering) on this machine's CPU; the thesis "
            "timed a GTX 1060.", "",
            "`label acc ours` weighs the CNN's probabilities by how well each label's rolling friction, radius and "
            "colour explain the motion of the sphere's buffer centres, its circle and its colour; `CNN alone` is the "
            "CNN's own label on the same proposals; the thesis's estimator takes the CNN's label.", "",
            table(head + ["published time", "published label acc"], rows), ""]


def time_breakdown_table(params: dict, res, published: dict) -> list[str]:
    rows = per_cell(params, res.eval, lambda s, flow, m: [s, flow, *(f"{1e3 * m['inference_s']['breakdown'][k]:.1f}"
                                                                   for k in ("flow", "detection", "cnn", "physics"))])
    return ["Breakdown of our time per prediction (ms):", "",
            table(["setting", "flow", "flow", "detection", "CNN", "physics"], rows), ""]


def error_table(params: dict, res, published: dict) -> list[str]:
    """Tables 5.4 and 5.5."""
    rows = []
    for s in params["grid"]["settings"]:
        for flow in params["grid"]["flows"]:
            pub = published["errors"].get(s, {}).get(flow)
            for e in ESTIMATORS:
                m = res.eval(s, flow, estimator=e)
                if m:
                    rows.append([s, flow, e, *(mean_pm_sd(m["position_error"][k]) for k in STEPS),
                                 *(mean_pm_sd(m["velocity_error"][k]) for k in STEPS)])
            if pub:
                rows.append([s, flow, "published", *(fmt(v, 2) for v in pub["position"]),
                             *(fmt(v, 2) for v in pub["velocity"])])
    return ["## Position and velocity error at future steps (Tables 5.4 and 5.5)", "",
            "Mean L1 in pixels (position) and pixels per frame (velocity) over matched spheres, "
            "± the standard deviation over spheres.", "",
            table(["setting", "flow", "estimator", *(f"pos {k}" for k in STEPS), *(f"vel {k}" for k in STEPS)], rows), ""]


def millimetre_table(params: dict, res, published: dict) -> list[str]:
    m0 = res.eval(params["grid"]["settings"][0], params["grid"]["flows"][0])
    if not m0:
        return []
    mm = m0["mm_per_px"]
    rows = []
    for s in params["grid"]["settings"]:
        for flow in params["grid"]["flows"]:
            for e in ESTIMATORS:
                m = res.eval(s, flow, estimator=e)
                if m:
                    rows.append([s, flow, e, *(fmt(m["position_error"][k]["mean"] * mm, 1) for k in STEPS)])
    return [f"The same position errors in millimetres ({mm:.3f} mm per pixel at floor level):", "",
            table(["setting", "flow", "estimator", *(f"pos {k} (mm)" for k in STEPS)], rows), ""]


def reference_table(params: dict, res, published: dict) -> list[str]:
    f0 = params["grid"]["flows"][0]
    if not res.eval(params["grid"]["settings"][0], f0):
        return []
    rows = []
    for s in params["grid"]["settings"]:
        m = res.eval(s, f0)
        if not m:
            continue
        for name, ref in m["reference"].items():
            rows.append([s, name, *(fmt(ref["position_error"][k]["mean"], 3) if ref["position_error"][k] else "—"
                                    for k in STEPS)])
        rows.append([s, f"ours ({f0})", *(fmt(m["position_error"][k]["mean"], 3) for k in STEPS)])
    return ["Reference rollouts isolating the error sources (position error in pixels): from the exact true "
            "state (the physics round trip), from the true linear state with the rolling spin, from the true "
            "state with our estimator's labels (`gt_state_cnn_labels`), and ours.", "",
            table(["setting", "start state", *(f"pos {k}" for k in STEPS)], rows), ""]


def ablation_table(params: dict, res, published: dict) -> list[str]:
    """Table 5.6."""
    ab, var = params["grid"]["ablation"], params["grid"]["variants"]
    rows = []
    for s in ab["settings"]:
        cells = [(flow, kind) for flow in params["grid"]["flows"] for kind in (MAIN_INPUT, *ab["inputs"])]
        cells += [(flow, kind) for flow in var["flows"] for kind in var["inputs"] if kind in INPUTS]
        for flow, kind in cells:
            key = "buffer" if kind == "buffer" else f"{flow}/{kind}"
            pub = published["input_ablation_friction"].get(key, {}) if s == "friction" else {}
            for e in ESTIMATORS:
                m = res.eval(s, flow, kind, e)
                if m:
                    rows.append([s, flow, kind, e, f"{fmt(m['inference_s']['mean'])} ± {fmt(m['inference_s']['sd'])}",
                                 fmt(m["label_accuracy"]), fmt(m["label_accuracy_cnn"]),
                                 fmt(pub.get("label_accuracy"))])
    return ["## Input ablation (Table 5.6)", "",
            table(["setting", "flow", "CNN input", "estimator", "time (s)", "label acc", "CNN alone",
                   "published label acc"], rows), ""]


def crop_table(params: dict, res, published: dict) -> list[str]:
    var, tr = params["grid"]["variants"], params["train"]
    rows = []
    for s in var["settings"]:
        for flow in var["flows"]:
            for kind in var["inputs"]:
                base = kind.removesuffix(FULL_FRAME)
                if base == kind:
                    continue
                crop, full = res.eval(s, flow, base), res.eval(s, flow, kind)
                if crop and full:
                    for what, key in (("CNN alone", "label_accuracy_cnn"), ("our estimator", "label_accuracy")):
                        rows.append([s, flow, base, what, fmt(crop[key]), fmt(full[key]), fmt(crop[key] - full[key])])
    return ["## What cropping costs", "",
            f"The CPU profile feeds the CNN a {tr['crop']}-pixel crop around the proposal's q centres resized to "
            f"{tr['size']} px; the thesis fed full frames. Same network, same training budget, the full frame "
            f"resized to {tr['size']} px instead (label accuracy on our proposals):", "",
            table(["setting", "flow", "input", "labels", "crop", "full frame", "crop - full"], rows), ""]


def flow_table(params: dict, res, published: dict) -> list[str]:
    rows = per_cell(params, res.flow, lambda s, flow, m: [s, flow, fmt(m["flow_epe"]["mask"], 3),
                                                           fmt(m["flow_epe"]["frame"], 3), f"{m['ms_per_pair']:.1f}",
                                                           f"{m['npz_kb_per_sim']:.0f}"])
    return ["## Optical flow end-point error", "",
            "Test split, against ground-truth flow (a sphere's pixels move with its projected centre; background 0), "
            "forward and backward pairs of the buffer windows. Farnebäck runs on frames resized by "
            f"{params['flow']['farneback']['scale']}, SpyNet by {params['flow']['spynet']['scale']} (the thesis: full "
            "size).", "",
            table(["setting", "flow", "EPE in masks (px)", "EPE over frame (px)", "ms per pair", "npz kB per sim"],
                  rows), ""]


TABLES = (header, detection_table, proposal_table, reconstruction_table, time_label_table, time_breakdown_table,
          error_table, millimetre_table, reference_table, ablation_table, crop_table, flow_table)


def markdown(params: dict, res, published: dict) -> str:
    """The report's tables, in order."""
    return "\n".join(line for section in TABLES for line in section(params, res, published))


def figures_section(params: dict, flow: str) -> list[str]:
    return ["", "## Figures", "",
            "Position and velocity error against the future step, ± SD over spheres (Figs 5.1, 5.2):", "",
            "![position error](figures/position_error.png)", "", "![velocity error](figures/velocity_error.png)", "",
            f"Actual and predicted frames at t+q+{', '.join(STEPS)} for a fresh 7-sphere test scene per "
            f"setting, our estimator with {flow} flow (Fig 5.3):", "", "![qualitative](figures/qualitative.png)", "",
            "Animations (actual | predicted, 20 future frames): " +
            ", ".join(f"[{s}](figures/rollout_{s}.gif)" for s in params["grid"]["settings"]), ""]


def notes_section(params: dict, res, published: dict) -> list[str]:
    worse, behind = worse_than_thesis(params, res, published), worse_than_baseline(params, res)
    return (["## Still worse than the thesis", ""] + ([f"- {w}" for w in worse] or ["- nothing in these tables."])
            + ["", "## Where our estimator trails the thesis's estimator in this run", "",
               "Same windows, same CNN, every evaluated row of the grid.", ""]
            + ([f"- {w}" for w in behind] or ["- nowhere: ours is at least as good in every row and every column."])
            + [""])


def document(params: dict, res, published: dict, flow: str) -> str:
    """reports/README.md: the tables, the figures (drawn by the report stage with `flow`), what is still worse."""
    return (markdown(params, res, published) + "\n".join(figures_section(params, flow)) + "\n"
            + "\n".join(notes_section(params, res, published)))


def evaluated(params: dict) -> list[tuple[str, str, str]]:
    """Every (setting, flow, input) the grid evaluates."""
    g = params["grid"]
    cells = [(s, f, MAIN_INPUT) for s in g["settings"] for f in g["flows"]]
    for part in (g["ablation"], g["variants"]):
        cells += [(s, f, k) for s in part["settings"] for f in part["flows"] for k in part["inputs"]]
    return cells


def worse_than_baseline(params: dict, res) -> list[str]:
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


def worse_than_thesis(params: dict, res, thesis: dict) -> list[str]:
    """Rows where our estimator is worse than the published number."""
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


def error_figure(params: dict, res, key: str, ylabel: str, path: Path) -> None:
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
