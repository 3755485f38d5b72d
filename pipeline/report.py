"""The report: the thesis's Tables 5.1-5.6 with our numbers beside the published ones, and figures.

Formatting only: the numbers come from `res` (what evaluate, proposals and flow wrote: `eval`, `proposals`,
`flow`, `steps`, read by the report stage) and `published` (the thesis's own numbers).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from pipeline.cnn_inputs import INPUTS, MAIN_INPUT
from pipeline.deanimate import (BOUNCE_FRAMES, BOUNCE_ITERATIONS, BOUNCE_SPIN, EARLY_BOUNCE, ESTIMATORS,
                                LAUNCH_VELOCITY, REPLAY_FIT, REPLAY_HEIGHT, REPLAY_START, SPIN_BRAKING, THROUGH,
                                WALL_ITERATIONS, WALL_OR_COLLISION, WALL_SPIN)
from pipeline.evaluation import BOUND_REFERENCE, REPORT_STEPS
from pipeline.evidence import ACCEL_SD, CHROMA_SD, LAUNCH_SHARE, OTHER, RADIUS_SD, SLIPPING
from pipeline.motion import SLIDING_BAND
from pipeline.scene import SCORED_SPLITS

STEPS = tuple(str(k) for k in REPORT_STEPS)  # the keys of the metrics files


def fmt(x, digits=4) -> str:
    return "—" if x is None else f"{x:.{digits}f}"


def mean_pm_sd(m: dict) -> str:
    """The mean ± the SD over windows (eq. 4.16's error of a window, as Table 5.5 spreads it)."""
    return f"{fmt(m['mean'], 2)} ± {fmt(m['window_sd'], 2)}"


def with_ci(row: dict | None, digits=4) -> str:
    """A value with its 95% interval, from a compare.json entry ({"value": v, "ci": [lo, hi]})."""
    if not row:
        return "—"
    lo, hi = row["ci"]
    return f"{fmt(row['value'], digits)} [{fmt(lo, digits)}, {fmt(hi, digits)}]"


MARK = {"better": "**better**", "worse": "**worse**", "smaller": "**smaller**", "larger": "**larger**",
        "no difference measured": "≈"}


def marked(diff: dict, digits: int) -> str:
    """A difference with its 95% interval and its verdict's mark ({"value", "ci", "verdict"})."""
    return f"{with_ci(diff, digits)} {MARK[diff['verdict']]}"


def stat(res, setting, flow, kind=MAIN_INPUT, split="test", name="", estimator="ours") -> dict | None:
    """One statistic's row of compare.json: for an estimator ({"value", "ci"}) or the difference
    (estimator `ours_minus_thesis`: {"value", "ci", "verdict"})."""
    c = res.compare(setting, flow, kind, split)
    return c[name][estimator] if c and name in c else None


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
            f"q = {params['buffer']['q']}, windows per simulation drawn uniformly from all valid starts: "
            f"{params['flow']['windows']['val']} (val), {params['flow']['windows']['test']} (test). `ours` and `thesis` "
            f"are two estimators run side by side on the same data with the same CNN; `published` is the thesis's own "
            f"number (another draw of simulations, a GPU), shown as published.", "",
            "Every choice of a constant was made on the val split (\"How choices were made\"); the tables report the "
            "test split, scored once. Brackets are 95% intervals from a bootstrap over whole test simulations "
            f"({params['evaluate']['bootstrap']} resamples), paired where two estimators are compared (the same "
            "resampled windows for both); a difference is called better or worse only where its interval excludes "
            "zero.", "", "Regenerate with `dvc repro` (this file is the `report` stage's output).", ""]


def detection_table(params: dict, res, published: dict) -> list[str]:
    """Table 5.1."""
    f0 = params["grid"]["flows"][0]
    out = ["## Object proposals (Table 5.1)", "",
           "Detection at t+q; a true positive is a ground-truth circle whose best IoU > 0.8 is with a proposal "
           "not already matched. Accuracy = TP / (TP + FP + FN).", ""]
    rows = []
    for s in params["grid"]["settings"]:
        for est in ESTIMATORS:
            if res.eval(s, f0, estimator=est):
                rows.append([s, est, *(with_ci(stat(res, s, f0, name=f"detection.{k}", estimator=est))
                                       for k in ("accuracy", "recall", "precision", "f1", "miou"))])
        p = published["detection"].get(s)
        if p:
            rows.append([s, "published", *(fmt(p[k]) for k in ("accuracy", "recall", "precision", "f1", "miou"))])
    return out + [table(["setting", "estimator", "accuracy", "recall", "precision", "F1", "mIoU"], rows), ""]


def proposal_table(params: dict, res, published: dict) -> list[str]:
    rows = []
    for s in params["grid"]["settings"]:
        for flow in params["grid"]["flows"]:
            pm = res.proposals(s, flow)
            for split, det in ((split, det) for split in SCORED_SPLITS for det in ("ours", "thesis")
                               if pm and det in pm.get(split, {})):
                d = pm[split][det]
                rows.append([s, flow, split, det, fmt(d["centre_error_px"]["mean"], 3),
                             fmt(d["radius_error_px"]["mean"], 3),
                             fmt(d["velocity_l1"]["ours"]["mean"], 3), fmt(d["velocity_l1"]["ours"]["median"], 3),
                             fmt(d["velocity_l1"]["flow"]["mean"], 3), fmt(d["velocity_l1"]["flow"]["median"], 3)])
    return ["Proposal quality at t+q over the matched proposals (pixels; velocity in pixels per frame, L1 against "
            "the true instantaneous velocity): our velocity estimator and the thesis's flow-at-centre one, for each "
            "detector, on the val split (the proposals stage runs where flows are stored: train and val); the "
            "thesis's detector and flow velocity in the splits whose backward flows the flow stage stores "
            f"({', '.join(params['flow']['backward_splits'])}). Table 5.1 scores the detections on test.", "",
            table(["setting", "flow", "split", "detector", "centre err", "radius err", "v ours mean", "v ours median",
                   "v flow mean", "v flow median"], rows), ""]


def reconstruction_table(params: dict, res, published: dict) -> list[str]:
    """Table 5.2."""
    f0 = params["grid"]["flows"][0]
    rows = []
    for s in params["grid"]["settings"]:
        rows.append([s, *(with_ci(stat(res, s, f0, name="recon_mse", estimator=e)) for e in ESTIMATORS),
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
                          with_ci(stat(res, s, flow, name="label_accuracy", estimator=e))]
                if e == "ours":
                    cells.append(with_ci(stat(res, s, flow, name="label_accuracy_cnn", estimator=e)))
            cells += [f"{fmt(pub.get('time'))} ± {fmt(pub.get('time_sd'))}", fmt(pub.get("label_accuracy"))]
            rows.append(cells)
    head = ["setting", "flow"] + [h for e in ESTIMATORS
                                  for h in (f"time (s) {e}", f"label acc {e}", *(["CNN alone"] if e == "ours" else []))]
    return ["## Inference time and label accuracy (Table 5.3)", "",
            f"Time per prediction (flow + detection + CNN + physics, no rendering) on this machine's CPU, over the "
            f"first {params['evaluate']['timed_windows']} test windows with nothing else running; the thesis timed a "
            "GTX 1060.", "",
            "`label acc ours` weighs the CNN's probabilities by how well each label's rolling friction, radius and "
            "colour explain the motion of the sphere's buffer centres, its circle and its colour; `CNN alone` is the "
            "CNN's own label on the same proposals; the thesis's estimator takes the CNN's label.", "",
            table(head + ["published time", "published label acc"], rows), ""]


def time_breakdown_table(params: dict, res, published: dict) -> list[str]:
    rows = per_cell(params, res.eval, lambda s, flow, m: [s, flow, *(f"{1e3 * m['inference_s']['breakdown'][k]:.1f}"
                                                                   for k in ("flow", "detection", "cnn", "physics"))])
    return ["Breakdown of our time per prediction (ms): the flows ready (from the start, our detection inside it: it "
            "runs first), the CNN with the labels, the physics; the first, third and fourth add up to the total.", "",
            table(["setting", "flow", "flows ready", "of it detection", "CNN and labels", "physics"], rows), ""]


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
                rows.append([s, flow, "published", *(f"{fmt(v, 2)} ± {fmt(d, 2)}" for v, d in
                                                     zip(pub["position"], pub["position_sd"])),
                             *(f"{fmt(v, 2)} ± {fmt(d, 2)}" for v, d in zip(pub["velocity"], pub["velocity_sd"]))])
    return ["## Position and velocity error at future steps (Tables 5.4 and 5.5)", "",
            "Mean L1 in pixels (position) and pixels per frame (velocity) over matched spheres, "
            "± the standard deviation over windows of a window's error, the mean over its spheres (eqs. 4.16, 4.19: "
            "the thesis's error of a sample, whose SD Table 5.5 gives; 3 spheres a window there and here); the SD "
            "over spheres is in the tail table (published: Table 5.4 ± Table 5.5).", "",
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
            "state with our estimator's labels (`gt_state_cnn_labels`), from our estimator's state with each "
            "matched sphere's true spin (`estimate_true_spin`: what our spin costs) or only its true horizontal "
            "spin (`estimate_true_horizontal_spin`: the spin about the vertical axis, which a top view of a plain "
            "sphere does not show, stays ours), from our estimator's state with each matched sphere's true label "
            "(`estimate_true_labels`: what our labels cost on our state), and ours.", "",
            table(["setting", "start state", *(f"pos {k}" for k in STEPS)], rows), ""]


def tail_table(params: dict, res, published: dict) -> list[str]:
    """The last step's position error: the mean and SD (Tables 5.4, 5.5) beside the median and the 90th percentile."""
    k, rows = STEPS[-1], []
    for s in params["grid"]["settings"]:
        for flow in params["grid"]["flows"]:
            for e in ESTIMATORS:
                m = (res.eval(s, flow, estimator=e) or {}).get("position_error", {}).get(k)
                if m and "median" in m:
                    rows.append([s, flow, e, *(fmt(m[key], 2) for key in ("mean", "sd", "window_sd", "median", "p90"))])
            pub = published["errors"].get(s, {}).get(flow)
            if pub:
                rows.append([s, flow, "published", fmt(pub["position"][-1], 2), "—", fmt(pub["position_sd"][-1], 2),
                             "—", "—"])
    return [f"The tail of the position error at step {k} (pixels, over matched spheres): where the SD is larger "
            "than the mean, a few windows fail badly and the median says more of the typical window. The SD over "
            "windows spreads each window's mean over its spheres (eq. 4.16), as the thesis's Table 5.5 does; one "
            "sphere's failure weighs a third in it.", "",
            table(["setting", "flow", "estimator", "mean", "SD over spheres", "SD over windows", "median",
                   "90th percentile"], rows), ""]


CONDITION_NAMES = {"start": "window start (frames)", "slipping": "slips at t+q", "collision_buffer": "collides in the buffer",
                   "collision_horizon": "collides in the horizon"}


def breakdown_table(params: dict, res, published: dict) -> list[str]:
    """Where the error at the last step comes from: ours, ours with the true labels and the true linear state with
    the rolling spin, by what each sphere's true motion does (pipeline.evaluation.conditions)."""
    f0, rows, step = params["grid"]["flows"][0], [], None
    for s in params["grid"]["settings"]:
        by = (res.eval(s, f0) or {}).get("position_error_by")
        if not by:
            continue
        step, ours, linear, labelled = by["step"], by["estimator"], by["gt_linear_rolling_spin"], by["estimate_true_labels"]
        for name, label in CONDITION_NAMES.items():
            for value, d in ours.get(name, {}).items():
                ref, right = linear.get(name, {}).get(value), labelled.get(name, {}).get(value)
                rows.append([s, label, value, d["n"], *(fmt(d[key], 2) for key in ("mean", "median", "p90")),
                             fmt(right["mean"], 2) if right else "—",
                             *((fmt(ref[key], 2) for key in ("mean", "median")) if ref else ("—", "—"))])
    if not rows:
        return []
    return [f"## Where the error at step {step} comes from", "",
            f"Position error at step {step} ({f0}, test split, pixels) by what each matched sphere's true motion does: "
            "the window's start (frame t; spheres start without spin and slide), whether it slips at t+q (the contact "
            "point moves faster than 0.05 m/s: the rolling spin the thesis's estimator assumes is wrong), and whether it "
            "collides (its velocity changes by more than 0.3 m/s in a frame) inside the buffer or the horizon. "
            "Beside ours, ours with each sphere's true label (`estimate_true_labels`: what our labels cost) and the true "
            "linear state with the rolling spin (what the rolling assumption alone costs).", "",
            table(["setting", "condition", "value", "spheres", "ours mean", "ours median", "ours p90",
                   "ours, true labels, mean", "true linear state mean", "true linear state median"], rows), ""]


def spin_table(params: dict, res, published: dict) -> list[str]:
    """The spin at t+q each estimator puts on the matched spheres: its error and whether it slips, against the truth."""
    rows = []
    for s in params["grid"]["settings"]:
        for flow in params["grid"]["flows"]:
            for e in ESTIMATORS:
                ms = [res.eval(s, flow, estimator=e, split=split) or {} for split in SCORED_SPLITS]
                if all(m.get("spin_error") for m in ms):
                    rows.append([s, flow, e, *(cell for m in ms for cell in (
                        fmt(m["spin_error"]["mean"], 2), fmt(m["spin_error"]["median"], 2),
                        fmt(m["spin_error_vertical"]["mean"], 2) if m.get("spin_error_vertical") else "—",
                        fmt(m["slip_accuracy"], 3)))])
    if not rows:
        return []
    return ["## The spin at t+q", "",
            "The horizontal angular velocity each estimator starts its rollout with, against the truth (rad/s), and "
            "how often it says rightly whether the sphere slips (contact point faster than 0.05 m/s) or rolls. The "
            "thesis's estimator puts the rolling spin on every sphere; ours (`evaluate.spin: launch`, "
            "pipeline/deanimate.py) the spin of sliding since the launch and, through a collision in the buffer's "
            "last frame, the state a frame of PyBullet carries, and the spin about the vertical that a wall left "
            "(`WALL_SPIN`; the thesis's puts none). The vertical spin error is its own column: no frame shows that "
            "spin, and it turns the sphere's next bounce.", "",
            table(["setting", "flow", "estimator", *(f"{what} {split}" for split in SCORED_SPLITS
                                                   for what in ("spin error mean", "median", "vertical spin error mean",
                                                                "slip right"))], rows), ""]


def yaml_value(v) -> str:
    """A config value as conf/ spells it (true, not True)."""
    return str(v).lower() if isinstance(v, bool) else str(v)


ABLATED = (("label acc", "label_accuracy", 3), ("mIoU", "miou", 4), ("pos 1", "position_1", 3),
           ("pos 20", "position_20", 2), ("vel 1", "velocity_1", 3), ("recon MSE", "recon_mse", 5))


def ablation_row(m: dict) -> dict:
    """An estimator's metrics (an evaluate stage's ours.json or thesis.json) as the ablation's rows hold them."""
    return {"label_accuracy": m["label_accuracy"], "miou": m["detection"]["miou"],
            "position_1": m["position_error"]["1"]["mean"], "position_20": m["position_error"]["20"]["mean"],
            "velocity_1": m["velocity_error"]["1"]["mean"], "recon_mse": m["recon_mse"]}


def parts_section(params: dict, res, published: dict) -> list[str]:
    """Ours on val as configured and with each part (pipeline.deanimate.PARTS) switched in turn
    (experiments/choices.json "ablation"), the thesis's estimator beside: what each part buys."""
    ab = (res.choices() or {}).get("ablation")
    if not ab:
        return []
    ev = params["evaluate"]
    rows, ours, labels = [], [], {}
    for s, variants in ab["settings"].items():
        for name, m in variants.items():
            labels[name] = {"ours": "ours as configured", "thesis": "the thesis's estimator"}.get(name) or \
                f"ours, `{name}: {yaml_value(m['value'])}`"
            rows.append([s, labels[name], *(fmt(m[key], d) for _, key, d in ABLATED)])
            if name == "ours":
                ours.append(m["position_20"])
    pairs = ab.get("paired") or {}
    ranked = sorted((n for n in pairs if n in ab.get("parts", [])), key=lambda n: -pairs[n]["position.20"]["value"])
    worst = (f"the part whose loss costs most there is `{ranked[0]}` ({with_ci(pairs[ranked[0]]['position.20'], 2)} "
             "px more without it, over the spheres both matched: the second table). ") if ranked else ""
    diffs = [[labels[name], *(marked(diff[k], d) for k, d in (("label_accuracy", 3), ("position.1", 3),
                                                              ("position.20", 2))), str(diff.get("spheres", "—"))]
             for name, diff in pairs.items()]
    picked = rule_picks({name: diff for name, diff in pairs.items() if name in ab.get("parts", [])})
    # Its rows of ours as configured and of the thesis's estimator are this run's val numbers, or it was measured
    # on another state of the method.
    stale = [f"{s}/{e}" for s in ab["settings"] for e in ESTIMATORS
             if (m := res.eval(s, "farneback", MAIN_INPUT, e, split="val")) is None
             or (row := ablation_row(m)) != {k: ab["settings"][s][e][k] for k in row}]
    baseline = ("Its rows of ours as configured and of the thesis's estimator are this run's val numbers. " if not stale
                else f"**Its rows of ours as configured and of the thesis's estimator are not this run's val numbers** "
                f"({', '.join(stale)}): the table holds another state of the method, and `python -m experiments.choices "
                "--only ablation` measures it again. ")
    paired_table = ["Each switched part (and the thesis's estimator) minus ours as configured, on every setting's val "
                    "simulations together, with the 95% interval of the paired bootstrap over simulations, over the "
                    "true spheres both matched (each switched part scored beside ours as configured in one run; "
                    "`detector: thesis` and the thesis's estimator miss some); "
                    "**better** or **worse** where it excludes zero, ≈ where no difference was measured (the rule of "
                    "\"How choices were made\" " + ("keeps every part as configured" if picked is None else
                                                   f"switches to {labels[picked]}") + "):", "",
                    table(["switched", "label acc", "pos 1", "pos 20", "spheres both matched"], diffs), ""] \
        if diffs else []
    return ["## What each part of ours buys (val)", "",
            "Ours on the val windows (farneback) as configured, then with one part at a time switched to its "
            "other choice: the thesis's, or where ours is the thesis's, the alternative "
            "(`dvc exp run -S evaluate.<part>=<value>` runs the same on the whole grid; "
            f"`python -m experiments.choices --only ablation`, measured at {ab['commit']}). {baseline}The configured "
            "parts: " + ", ".join(f"`{k}: {yaml_value(ev[k])}`" for k in ab.get("parts", [])) + ". "
            f"Averaged over the settings, ours' step-20 error on val is {np.mean(ours):.2f} px as configured"
            f"{'; ' + worst if worst else '. '}"
            "The test split was scored once, as configured: the tables above.", "",
            table(["setting", "estimator", *(name for name, _, _ in ABLATED)], rows), "", *paired_table]


def not_this_run(cells: dict, res) -> list[str]:
    """The numbers of `cells` ({setting: {flow: {split: {key: {estimator: {value, ci}}}}}}, experiments/buffer_q.json's
    baseline) that this run's compare.json files do not hold: where any does, the experiments beside it were
    measured on another state of the method than this run's."""
    out = []
    for setting, flows in cells.items():
        for flow, splits in flows.items():
            for split, keys in splits.items():
                here = res.compare(setting, flow, MAIN_INPUT, split) or {}
                for key, estimators in keys.items():
                    for e, row in estimators.items():
                        value = here.get(key, {}).get(e, {}).get("value")
                        if value != row["value"]:
                            out.append(f"{setting}/{flow} {split} {key} {e}: {fmt(row['value'], 3)} there, "
                                       f"{fmt(value, 3)} here")
    return out


def buffer_q_section(params: dict, res, published: dict) -> list[str]:
    """Label accuracy and position error for each buffer size q, each q a DVC experiment (experiments/buffer_q.py)."""
    bq = res.buffer_q()
    if not bq:
        return []
    qs = sorted(bq["q"], key=int)
    base = str(params["buffer"]["q"])
    stale = not_this_run(bq["q"][base], res) if base in bq["q"] else []
    n = sum(len(estimators) for flows in bq["q"].get(base, {}).values() for splits in flows.values()
            for keys in splits.values() for estimators in keys.values())
    baseline = (f"none is this run's q = {base}" if base not in bq["q"] else
                f"q = {base} is the run they were measured beside" if stale else f"q = {base} is this run")
    note = (f"**That q = {base} is not this run's** ({len(stale)} of {n} numbers differ, e.g. {stale[0]}): the "
            "table holds another state of the method, and `python -m experiments.buffer_q` measures it again. "
            if stale else "")
    rows = []
    for s in bq["settings"]:
        for q in qs:
            for flow, splits in bq["q"][q].get(s, {}).items():
                for e in ESTIMATORS:
                    rows.append([s, q, flow, e, *(with_ci(splits[split][key][e], d) for split in SCORED_SPLITS
                                                  for key, d in (("label_accuracy", 3), ("position.20", 2)))])
    val = {q: np.mean([splits["val"]["position.20"]["ours"]["value"] for s in bq["settings"]
                       for splits in bq["q"][q][s].values()]) for q in qs}
    best = min(qs, key=val.get)

    def met(key, ok) -> str:  # how many of ours' test cells meet a target, ok(setting, value), at each q
        counts = []
        for q in qs:
            cells = [(s, splits["test"][key]["ours"]["value"]) for s in bq["settings"]
                     for splits in bq["q"][q][s].values()]
            counts.append(f"{sum(ok(s, v) for s, v in cells)} of {len(cells)} at q = {q}")
        return ", ".join(counts)
    bounds = ", ".join(sorted({fmt(label_bound(s), 2) for s in bq["settings"]}))
    targets = (f"On test, ours meets the label target (>= {bounds}) in "
               f"{met('label_accuracy', lambda s, v: v >= label_bound(s))}; position at step 1 <= "
               f"{STEP1_BOUND} px in {met('position.1', lambda s, v: v <= STEP1_BOUND)}; velocity at step 1 <= "
               f"{STEP1_BOUND} px/frame in {met('velocity.1', lambda s, v: v <= STEP1_BOUND)}. ")
    return ["## The buffer size", "",
            f"Label accuracy and position error at step 20 (pixels) with 95% intervals for q = {', '.join(qs)} "
            f"buffer frames, val and test: {baseline}, each other q a DVC experiment "
            f"on the same data (`python -m experiments.buffer_q`, measured at {bq['commit']}; "
            "`dvc exp run -S buffer.q=5` reruns the flow, proposal, train and evaluate stages). "
            f"{note}On val, ours' step-20 error averaged over these cells is lowest at q = {best} "
            f"({', '.join(f'q = {q}: {val[q]:.2f} px' for q in qs)}); q = {params['buffer']['q']} stays the default "
            "because it is the thesis's buffer, so the tables above compare with the published ones. "
            f"{targets}The figure draws the test split. ![buffer size](figures/buffer_q.png)", "",
            table(["setting", "q", "flow", "estimator", *(f"{what} {split}" for split in SCORED_SPLITS
                                                        for what in ("label accuracy", "pos 20"))], rows), ""]


def buffer_q_figure(bq: dict, path: Path) -> None:
    """Label accuracy and step-20 position error on the test split against q, ours and the thesis's estimator."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    qs = sorted(bq["q"], key=int)
    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for ax, key, label in zip(axes, ("label_accuracy", "position.20"), ("label accuracy", "position error at step 20 (px)")):
        for s in bq["settings"]:
            for flow in bq["q"][qs[0]][s]:
                for e, style in zip(ESTIMATORS, ("-", ":")):
                    rows = [bq["q"][q][s][flow]["test"][key][e] for q in qs]
                    lo, hi = (np.array([r["ci"][i] for r in rows]) for i in (0, 1))
                    mid = np.array([r["value"] for r in rows])
                    ax.errorbar([int(q) for q in qs], mid, yerr=[mid - lo, hi - mid], linestyle=style, marker="o",
                                capsize=3, label=f"{s} {flow} {e}")
        ax.set_xlabel("buffer frames q")
        ax.set_ylabel(label)
        ax.set_xticks([int(q) for q in qs])
    axes[1].legend(fontsize=6, ncol=2)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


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
                                 with_ci(stat(res, s, flow, kind, name="label_accuracy", estimator=e)),
                                 with_ci(stat(res, s, flow, kind, name="label_accuracy_cnn", estimator=e)),
                                 fmt(pub.get("label_accuracy"))])
    return ["## Input ablation (Table 5.6)", "",
            table(["setting", "flow", "CNN input", "estimator", "time (s)", "label acc", "CNN alone",
                   "published label acc"], rows), ""]


def flow_table(params: dict, res, published: dict) -> list[str]:
    rows = per_cell(params, res.flow, lambda s, flow, m: [s, flow, *(fmt(m["flow_epe"]["val"][k], 3)
                                                                     for k in ("mask", "frame")),
                                                           f"{m['ms_per_pair']:.1f}", f"{m['npz_kb_per_sim']:.0f}"])
    return ["## Optical flow end-point error", "",
            "Val split (the flow stage stores the flows of train and val, which later stages read; the evaluate "
            "stage computes its own from the test frames), against ground-truth flow (a sphere's pixels move with "
            "its projected centre; background 0), forward and backward pairs of the buffer windows. Farnebäck runs "
            f"on frames resized by {params['flow']['farneback']['scale']}, SpyNet by "
            f"{params['flow']['spynet']['scale']} (the thesis: full size). `ms per pair` is the flow stage's: a "
            "worker's time per pair, reading the frames and scoring them included, with the workers side by side "
            "on this machine's cores (SpyNet's on one torch thread each); the SpyNet rows of \"How choices were "
            f"made\" give the median of 20 pairs, each alone on `cpu.threads` ({params['cpu']['threads']}) threads.",
            "",
            table(["setting", "flow", "val EPE in masks (px)", "val EPE over frame (px)", "ms per pair",
                   "npz kB per sim"], rows), "", *spynet_floor_note(params, res), ""]


def spynet_floor_note(params: dict, res) -> list[str]:
    """How the true flow resized to SpyNet's scale and back compares with Farnebäck (experiments/choices.json)."""
    floor = ((res.choices() or {}).get("spynet_floor") or {}).get("settings", {})
    fb = {s: (res.flow(s, "farneback") or {}).get("flow_epe", {}).get("val") for s in params["grid"]["settings"]}
    if not floor or not all(fb.values()):
        return []
    lines = []
    for name, by in floor.items():
        if name.startswith("scale "):
            above = [s for s in fb if s in by and by[s]["mask"] > fb[s]["mask"]]
            lines.append(f"- SpyNet at {name}: the true flow resized down and back, with no network, has val EPE "
                         f"{' / '.join(fmt(by[s]['mask'], 3) for s in fb if s in by)} px in the masks, above "
                         f"Farnebäck's in {len(above)} of {len(fb)} settings"
                         + (f" ({', '.join(above)})." if above else "."))
    return ["What the resize alone costs SpyNet (`python -m experiments.choices --only spynet_floor`, measured at "
            f"{res.choices()['spynet_floor']['commit']}; settings {' / '.join(fb)}):", "", *lines]


P1 = ("position_1", "position error at step 1 (px)", 3)
P20 = ("position_20", "position error at step 20 (px)", 2)


DECIDES = "position.20"  # the selection rule's one criterion: the goal, the step-20 position error


def rule_picks(paired: dict) -> str | None:
    """The selection rule on a val sweep's paired differences ({value: {statistic: difference}}, each other
    value minus the configured one, as experiments.choices.paired gives them): the configured value stays
    unless another's step-20 difference is `better` (its 95% interval below zero); then the best of those.
    Step 1 and label accuracy are shown beside it and never decide: with one criterion, no value wins by
    whichever of several statistics happens to favour it."""
    better = {v: d[DECIDES]["value"] for v, d in paired.items() if d[DECIDES]["verdict"] == "better"}
    return min(better, key=better.get) if better else None


PAIRED_WHAT = ("ours' val position error at steps 1 and 20 (px), every setting's simulations together: each other "
               "value minus the configured one, 95% paired interval")


def paired_cells(paired: dict, values: list[str]) -> str:
    """Each value's paired differences from the configured one at steps 1 and 20 (experiments.choices.paired), the
    verdict marked where its interval excludes zero."""
    return " / ".join(f"{v}: " + ", ".join(marked(paired[v][k], d) for k, d in (("position.1", 3), ("position.20", 2)))
                      for v in values)


def choices_section(params: dict, res, published: dict) -> list[str]:
    """Each tuned constant of the default profile beside the val number that chose it (experiments/choices.json
    and the pipeline's own val outputs)."""
    ch, settings, tr = res.choices(), params["grid"]["settings"], params["train"]
    out = ["## How choices were made", "",
           "Every constant below was chosen on the val split; the test split was scored once, for these tables. "
           "`experiments/choices.py` (run after `make run`) measures the alternatives on the val split through the "
           "pipeline's own functions into `experiments/choices.json`"
           + (f" (last run at commit {ch['commit']})." if ch else "; it has not been run, so only the pipeline's "
              "own val numbers are shown.") + " The rule for a module constant or a part of ours "
           "(`pipeline.report.rule_picks`): the configured value stays unless another value's val step-20 "
           "position error is lower with its paired 95% interval excluding zero; step 1 and label accuracy are "
           "shown and do not decide. Each sweep's row of paired intervals ends with what the rule does.", ""]
    rows = []
    flow_val = {s: (res.flow(s, "farneback") or {}).get("flow_epe", {}).get("val") for s in settings}
    scales = dict((ch or {}).get("farneback_scale", {}))
    if all(flow_val.values()):  # the configured scale: the flow stage's own val EPE
        scales[str(params["flow"]["farneback"]["scale"])] = flow_val
    for scale in sorted(scales, key=float):
        rows.append([f"`flow.farneback.scale` {scale}", "Farnebäck EPE in the sphere masks, val (px)",
                     " / ".join(fmt(scales[scale][s]["mask"], 3) for s in settings)])
    spynet = (ch or {}).get("spynet", {})
    for name, r in spynet.get("settings", {}).items():
        trained = f"trained in {r['train_s']:.0f} s, " if r.get("train_s") else "the train_spynet stage's, "
        learned = (f"; levels that learned: {', '.join(map(str, r['learned_levels'])) or 'none'}"
                   if "learned_levels" in r else "")
        rows.append([f"SpyNet {name} (`flow.spynet`; {trained}{fmt(r['ms_per_pair'], 1)} ms a pair{learned}; "
                     f"measured at {spynet['commit']})",
                     "SpyNet EPE in the sphere masks, val (px)",
                     " / ".join(fmt(r["epe"][s]["mask"], 3) for s in settings if s in r["epe"])])
    levels = (ch or {}).get("spynet_levels", {})
    for name, r in levels.get("settings", {}).items():
        for where, what in (("mask", "in the sphere masks"), ("frame", "over the frame")):
            rows.append([f"SpyNet run {name} (`flow.spynet.train.skip_unlearned`; the same weights; "
                         f"{fmt(r['ms_per_pair'], 1)} ms a pair; measured at {levels['commit']})",
                         f"SpyNet EPE {what}, val (px)", " / ".join(fmt(r["epe"][s][where], 3) for s in settings)])
    # The rows above were measured at a commit: where their configured SpyNet's EPE is not this run's flow stage's,
    # this run's beside them (the model has changed since).
    here = {s: (res.flow(s, "spynet") or {}).get("flow_epe", {}).get("val") for s in settings}
    then = spynet.get("settings", {}).get("as configured", {}).get("epe", {})
    if spynet and all(here.values()) and any((then.get(s) or {}).get("mask") != here[s]["mask"] for s in settings):
        rows.append(["SpyNet as configured, this run's (the flow stage's; **not the model the SpyNet rows above "
                     "measured**)", "SpyNet EPE in the sphere masks, val (px)",
                     " / ".join(fmt(here[s]["mask"], 3) for s in settings)])
    floor = (ch or {}).get("spynet_floor", {})
    for name, by in floor.get("settings", {}).items():
        what = ("the zero flow (a SpyNet whose output died)" if name == "zero flow" else
                f"the true flow resized to {name} and back, as SpyNet's target and output are (no network)")
        rows.append([f"{what}; measured at {floor['commit']}", "EPE in the sphere masks, val (px)",
                     " / ".join(fmt(by[s]["mask"], 3) for s in settings if s in by)])
    default = {s: res.training(s, "farneback") for s in settings}
    if all(default.values()):
        rows.append(["the default regime (README)", "CNN alone, val accuracy (farneback, buffer_flow)",
                     " / ".join(fmt(default[s]["val_accuracy"], 3) for s in settings)])
    runs = (ch or {}).get("cnn", {})
    for name in next(iter(runs.values()), {}):
        change = ", ".join(f"`train.{k}` {v}" for k, v in runs[settings[0]][name].items()
                           if k not in ("val_accuracy", "train_samples"))
        rows.append([change, "CNN alone, val accuracy (farneback, buffer_flow)",
                     " / ".join(fmt(runs[s][name]["val_accuracy"], 3) for s in settings if s in runs)])
    for setting, curve in (ch or {}).get("learning_curve", {}).items():
        by_its = {int(r["iterations"]): r["val_accuracy"] for r in curve.values() if "iterations" in r}
        by_its[int(tr["iterations"])] = (default.get(setting) or {}).get("val_accuracy")
        rows.append([f"`train.iterations` ({setting}): " + ", ".join(map(str, sorted(by_its))),
                     "CNN alone, val accuracy (farneback)", " / ".join(fmt(by_its[n], 3) for n in sorted(by_its))])
        for r in (r for r in curve.values() if "train_sims" in r):
            rows.append([f"the first {r['train_sims']} of {params['generate']['sims']['train']} train simulations "
                         f"({setting})", "CNN alone, val accuracy (farneback): those / all",
                         f"{fmt(r['val_accuracy'], 3)} / {fmt(by_its[int(tr['iterations'])], 3)}"])
        for r in (r for r in curve.values() if r.get("crop") == 0):
            rows.append([f"`train.crop` {tr['crop']} against the full frame ({setting})",
                         "CNN alone, val accuracy (farneback): full frame / crop",
                         f"{fmt(r['val_accuracy'], 3)} / {fmt(by_its[int(tr['iterations'])], 3)}"])
        for r in (r for r in curve.values() if "size" in r):
            rows.append([f"`train.size` {r['size']} against {tr['size']} ({setting})",
                         "CNN alone, val accuracy (farneback)",
                         f"{fmt(r['val_accuracy'], 3)} / {fmt(by_its[int(tr['iterations'])], 3)}"])
    measured = (  # (choices.json key, the constant, its two values as named there and as printed, the val numbers)
        ("calibrate", "calibrate", ("false", "true"), "off / on", (("recon_mse", "reconstruction MSE", 5),
                                                                 ("miou", "detection mIoU", 4), P20)),
        ("spin", "spin", ("rolling", "launch"), "rolling / launch", (
            P1, P20, ("spin_error", "spin error at t+q (rad/s)", 2),
            ("slip_accuracy", "slips or rolls right", 3))),
        ("ablation", "fit", ("fit", "ours"), "last / buffer", (("miou", "detection mIoU", 4),
                                                              P1, P20)),
        ("ablation", "decision", ("decision", "ours"), "expected / map", (P1, P20)))
    for entry, constant, (a, b), named, keys in measured:
        got = (ch or {}).get(entry)
        for key, what, digits in keys if got else ():
            by = got["settings"]
            rows.append([f"`evaluate.{constant}` (ours; measured at {got['commit']})", f"ours' val {what}: {named}",
                         " / ".join(f"{fmt(by[s][a][key], digits)}, {fmt(by[s][b][key], digits)}"
                                    for s in settings if s in by)])
    swept = (("sliding_band", f"`SLIDING_BAND` {SLIDING_BAND} (pipeline/motion.py", "x mu_l g", (P1, P20)),
             ("accel_sd", f"`ACCEL_SD` {ACCEL_SD} px/frame² (pipeline/evidence.py", "px/frame²",
              (("label_accuracy", "label accuracy", 3), P20)),
             ("bounce_frames", f"`BOUNCE_FRAMES` {BOUNCE_FRAMES} (pipeline/deanimate.py", "frames", (P1, P20)),
             ("bounce_iterations", f"`BOUNCE_ITERATIONS` {BOUNCE_ITERATIONS} (pipeline/deanimate.py", "iterations",
              (P1, P20)),
             ("spin_braking", f"`SPIN_BRAKING` {SPIN_BRAKING} (pipeline/deanimate.py", "",
              (("spin_error", "spin error at t+q (rad/s)", 3), P1, P20)),
             ("through", f"`THROUGH` {THROUGH} (pipeline/deanimate.py", "", (P1, P20)),
             ("replay_start", f"`REPLAY_START` {REPLAY_START} (pipeline/deanimate.py", "", (P1, P20)),
             ("wall_spin", f"`WALL_SPIN` {WALL_SPIN} (pipeline/deanimate.py", "",
              (("spin_error_vertical", "vertical spin error at t+q (rad/s)", 3), P1, P20)),
             ("wall_iterations", f"`WALL_ITERATIONS` {WALL_ITERATIONS} (pipeline/deanimate.py", "iterations",
              (P1, P20)),
             ("wall_or_collision", f"`WALL_OR_COLLISION` {WALL_OR_COLLISION} (pipeline/deanimate.py", "",
              (("spin_error", "spin error at t+q (rad/s)", 3), P1, P20)),
             ("early_bounce", f"`EARLY_BOUNCE` {EARLY_BOUNCE} (pipeline/deanimate.py", "",
              (("spin_error_vertical", "vertical spin error at t+q (rad/s)", 3), P1, P20)),
             ("launch_velocity", f"`LAUNCH_VELOCITY` {LAUNCH_VELOCITY} (pipeline/deanimate.py", "",
              (P1, ("velocity_1", "velocity error at step 1 (px/frame)", 3), P20)),
             ("bounce_spin", f"`BOUNCE_SPIN` {BOUNCE_SPIN} (pipeline/deanimate.py", "",
              (("spin_error_vertical", "vertical spin error at t+q (rad/s)", 3), P1, P20)),
             ("replay_fit", f"`REPLAY_FIT` {REPLAY_FIT} (pipeline/deanimate.py", "", (P1, P20)),
             ("replay_height", f"`REPLAY_HEIGHT` {REPLAY_HEIGHT} (pipeline/deanimate.py", "",
              (P1, ("velocity_1", "velocity error at step 1 (px/frame)", 3), P20)),
             ("step1_together", "`STEP1_ALTERNATIVES` together, the alternatives above that each lowered step 1 "
              "(experiments/choices.py", "", (P1, ("velocity_1", "velocity error at step 1 (px/frame)", 3), P20)),
             ("launch_share", f"`LAUNCH_SHARE` {LAUNCH_SHARE} (pipeline/evidence.py", "share",
              (("label_accuracy", "label accuracy", 3), P20)))
    for entry, constant, unit, keys in swept:  # a module constant's val sweep (experiments.choices.module_constant)
        got = (ch or {}).get(entry)
        if not got:
            continue
        values = list(next(iter(got["settings"].values())))
        if unit:  # numbers, in order; named choices as swept
            values = sorted(values, key=float)
        for key, what, digits in keys:
            rows.append([f"{constant}; measured at {got['commit']})",
                         f"ours' val {what}: at {' / '.join(values)}{' ' + unit if unit else ''}",
                         " / ".join(", ".join(fmt(got["settings"][s][v][key], digits) for v in values)
                                    for s in settings if s in got["settings"])])
        if got.get("paired"):
            configured = next(v for v in values if v not in got["paired"])
            picked = rule_picks(got["paired"])
            rows.append([f"{constant}; measured at {got['commit']})", PAIRED_WHAT,
                         paired_cells(got["paired"], [v for v in values if v in got["paired"]])
                         + f"; the rule {'keeps ' + configured if picked is None else 'switches to ' + picked}"])
    for setting, flows in (ch or {}).get("detector_inputs", {}).items():
        for flow, r in flows.items():
            rows.append([f"training the CNN on our proposals only ({setting}, {flow})",
                         f"the same CNN on the {r['spheres']} val spheres both detectors found, fed our / the thesis "
                         "detector's circles: accuracy", f"{fmt(r['ours'], 3)} / {fmt(r['thesis'], 3)}"])
    pm = {s: (res.proposals(s, "farneback") or {}).get("val", {}).get("ours") for s in settings}
    if all(pm.values()):
        rows.append([f"`RADIUS_SD` {RADIUS_SD} px (pipeline/evidence.py)", "our circles' radius error, val (px)",
                     " / ".join(fmt(pm[s]["radius_error_px"]["mean"], 3) for s in settings)])
        rows.append([f"`ACCEL_SD` {ACCEL_SD} px/frame² (pipeline/evidence.py)",
                     "√6 x our centres' error, val: a second difference's noise (px/frame²)",
                     " / ".join(fmt(6 ** 0.5 * pm[s]["centre_error_px"]["mean"], 3) for s in settings)])
    ev = (ch or {}).get("evidence", {})
    if ev:
        rows.append([f"`CHROMA_SD` {CHROMA_SD} (pipeline/evidence.py)", "our colours' chromaticity error, val: mean, 95th pct",
                     " / ".join(f"{fmt(ev[s]['chroma_error']['mean'], 3)}, {fmt(ev[s]['chroma_error']['p95'], 3)}"
                                for s in settings if s in ev)])
        rows.append([f"`SLIPPING` {SLIPPING} (pipeline/evidence.py)", "share of spheres slipping at t+q, val",
                     " / ".join(fmt(ev[s]["slipping_share"], 3) for s in settings if s in ev)])
        rows.append([f"`OTHER` {OTHER} (pipeline/evidence.py)", "share of windows with a collision in the buffer, val",
                     " / ".join(fmt(ev[s]["collision_windows_share"], 3) for s in settings if s in ev)])
        if all("launch_share" in ev[s] for s in settings if s in ev):
            rows.append([f"`LAUNCH_SHARE` {LAUNCH_SHARE} (pipeline/evidence.py)",
                         "share of spheres that met nothing from their launch to t+q, val",
                         " / ".join(fmt(ev[s]["launch_share"], 3) for s in settings if s in ev)])
    out += [f"Values per setting ({' / '.join(settings)}):", "", table(["constant", "val number", "value"], rows), "",
            "Not tuned on any split: the detectors' thresholds (set from the geometry: a circle's fit residual, the "
            "sizes a set can hold) and our circle refinement's margins (`EDGE_SOFTNESS` in pipeline/detection.py: "
            "what the renderer's tessellated outline is off a circle, on spheres rendered apart from every split), the evidence's floors (how far one measurement may outweigh the CNN), SpyNet's "
            "scale and its number of iterations (chosen for cost: the SpyNet rows above say what twice each buys, "
            "and the resized true flow what no training at a scale undoes; its schedule and how its iterations "
            "are split between the levels are the val EPE's lowest of those rows at the same cost, and the levels "
            "it runs are the SpyNet run rows' lower val EPE, which is also the cheaper), and the "
            "profile's sizes (the time budget).", ""]
    return out


COMPARED = (("label accuracy", "label_accuracy", 3), ("detection F1", "detection.f1", 3),
            ("mIoU", "detection.miou", 4), ("recon MSE", "recon_mse", 4), *((f"pos {k}", f"position.{k}", 2)
                                                                             for k in STEPS),
            *((f"vel {k}", f"velocity.{k}", 2) for k in ("1", "20")), ("time (s)", "inference_s", 4))


def difference_table(params: dict, res, published: dict) -> list[str]:
    """Ours minus the thesis's estimator in every evaluated cell, with the paired interval."""
    rows = []
    for s, flow, kind in evaluated(params):
        if res.compare(s, flow, kind):
            diffs = [(stat(res, s, flow, kind, name=key, estimator="ours_minus_thesis"), digits)
                     for _, key, digits in COMPARED]
            common = stat(res, s, flow, kind, name="position.1", estimator="common")
            ours = res.eval(s, flow, kind)
            rows.append([s, flow, kind, f"{common['spheres']} of {ours['matched_spheres']}" if common and ours else "—",
                         *(marked(d, digits) if d else "—" for d, digits in diffs)])
    return ["## Ours against the thesis's estimator", "",
            "Ours minus the thesis's estimator on the same test windows with the same CNN, with the 95% interval of "
            "the paired bootstrap over simulations (time: over the timed windows); **better** or **worse** where the "
            "interval excludes zero, ≈ where no difference was measured. Higher is better for label accuracy, F1 and "
            "mIoU; lower for the rest. The label accuracy and the errors are taken over the spheres both estimators "
            "matched (`spheres`: of those ours matched), so that the thesis's detector, whose misses are mostly spheres "
            "that meet nothing in the horizon, is not scored on harder ones than ours; the tables above give each "
            "estimator over its own.", "",
            table(["setting", "flow", "input", "spheres", *(name for name, _, _ in COMPARED)], rows), ""]


def validation_table(params: dict, res, published: dict) -> list[str]:
    """The headline numbers of every main cell on val beside test."""
    keys = (("label acc", "label_accuracy", 3), ("CNN alone", "label_accuracy_cnn", 3), ("F1", "detection.f1", 3),
            ("pos 1", "position.1", 2), ("pos 20", "position.20", 2))
    rows = []
    for s in params["grid"]["settings"]:
        for flow in params["grid"]["flows"]:
            for e in ESTIMATORS:
                cells = [fmt((stat(res, s, flow, split=split, name=key, estimator=e) or {}).get("value"), d)
                         for _, key, d in keys for split in SCORED_SPLITS]
                if any(c != "—" for c in cells):
                    rows.append([s, flow, e, *cells])
    return ["## Validation beside test", "",
            f"The same numbers on the val split ({params['generate']['sims']['val']} simulations x "
            f"{params['flow']['windows']['val']} windows; what chose the constants) and on the test split.", "",
            table(["setting", "flow", "estimator", *(f"{name} {split}" for name, _, _ in keys for split in SCORED_SPLITS)],
                  rows), ""]


TABLES = (header, choices_section, detection_table, proposal_table, reconstruction_table, time_label_table,
          time_breakdown_table, error_table, tail_table, millimetre_table, reference_table, breakdown_table, spin_table,
          parts_section, buffer_q_section,
          difference_table, validation_table,
          ablation_table, flow_table)


def markdown(params: dict, res, published: dict) -> str:
    """The report's tables, in order."""
    return "\n".join(line for section in TABLES for line in section(params, res, published))


def figures_section(params: dict, flow: str) -> list[str]:
    return ["", "## Figures", "",
            "Position and velocity error against the future step over spheres (Figs 5.1, 5.2), a row per flow: "
            "each estimator's median (thick), the band from the 10th to the 90th percentile, and the mean (dashed):", "",
            "![position error](figures/position_error.png)", "", "![velocity error](figures/velocity_error.png)", "",
            f"Actual and predicted frames at t+q+{', '.join(STEPS)} for a fresh 7-sphere test scene per "
            f"setting, our estimator with {flow} flow (Fig 5.3):", "", "![qualitative](figures/qualitative.png)", "",
            "Animations (actual | predicted, 20 future frames): " +
            ", ".join(f"[{s}](figures/rollout_{s}.gif)" for s in params["grid"]["settings"]), ""]


# The targets our estimator is held to on the default profile (test split, every setting and flow).
STEP1_BOUND = 0.25          # px and px/frame: position and velocity error at step 1
HALF_OF_THESIS = 0.5        # step-20 position error over the thesis's estimator's in the same run
RECON_BOUND = 0.0008        # reconstruction MSE at t+q
LABEL_BOUNDS = {"friction": 0.90, "mass_friction": 0.90}  # label accuracy; 1.0 elsewhere (size and colour tell)
MIOU_BOUND = 0.996          # detection mIoU
TIME_BOUND = 0.050          # s per prediction on this machine's CPU


def label_bound(setting: str) -> float:
    """The label-accuracy target of a setting (LABEL_BOUNDS; 1.0 elsewhere)."""
    return LABEL_BOUNDS.get(setting, 1.0)


# The reference rollouts that each put one of our error sources right (pipeline.evaluation.REFERENCES): what it
# costs alone is ours minus the reference's.
FIXES = (("our state", "gt_state_cnn_labels"), ("our spin", "estimate_true_spin"),
         ("our labels", "estimate_true_labels"))


def sources_left(m: dict, what: str, k: str, stat: str, bound: float) -> str:
    """What each of our error sources costs alone in statistic `stat` ("mean", "window_sd") of the `what`
    ("position_error", "velocity_error") at step k, and which of them put right alone would meet `bound`."""
    ref = m["reference"]

    def of(key):
        return ((ref[key][what] or {}).get(k) or {}).get(stat)

    ours, costs, enough = m[what][k][stat], [], []
    for name, key in FIXES:
        if of(key) is None:
            continue
        text = f"{name} {fmt(ours - of(key), 2)}"
        if key == "estimate_true_spin" and of("estimate_true_horizontal_spin") is not None:
            text += f" (of it about the vertical {fmt(of('estimate_true_horizontal_spin') - of(key), 2)})"
        costs.append(text)
        if of(key) <= bound:
            enough.append(name)
    return (f"each alone costs: {', '.join(costs)}; put right alone, "
            + (f"{' or '.join(enough)} would meet it" if enough else "none would meet it"))


def buffer_share(by: dict) -> str:
    """How much of an error (by `conditions`, `StepErrors.breakdown`) the spheres colliding in the buffer carry."""
    groups = by["collision_buffer"]
    total = sum(g["mean"] * g["n"] for g in groups.values())
    hit = groups.get("true")
    if not hit or total <= 0:
        return ""
    return (f"spheres colliding in the buffer ({hit['n']} of {sum(g['n'] for g in groups.values())}) carry "
            f"{100 * hit['mean'] * hit['n'] / total:.0f}% of it")


def labels_left(m: dict) -> str:
    """Where our wrong labels are: among the spheres colliding in the buffer and the others, among those slipping
    at t+q (sliding, every rolling friction decelerates a sphere alike) and those rolling, and among those whose
    buffer's motion tells the frictions apart by our own evidence and the others; the splits overlap (a collision
    leaves a sphere slipping)."""
    by = m.get("label_accuracy_by") or {}
    parts = [f"{where}: {fmt(g['accuracy'], 2)} right of {g['n']} ({round((1 - g['accuracy']) * g['n'])} wrong)"
             for condition, named in (("collision_buffer", ("spheres colliding in the buffer", "the others")),
                                      ("slipping", ("slipping at t+q", "rolling")),
                                      ("motion_tells", ("the motion tells the frictions apart", "it does not")))
             for where, g in zip(named, (by.get(condition, {}).get(k) for k in ("true", "false"))) if g]
    return "; ".join(parts)


def time_left(m: dict) -> str:
    """Our time per prediction by part (ms): the flows ready (the detection runs first, inside it), the CNN with
    the labels, the physics."""
    b = {k: 1e3 * v for k, v in m["inference_s"]["breakdown"].items()}
    return (f"flows ready {b['flow']:.1f} (of it detection {b['detection']:.1f}), CNN and labels {b['cnn']:.1f}, "
            f"physics {b['physics']:.1f} ms")


def time_beside(thesis: dict | None, ours: dict | None) -> str:
    """The thesis's estimator's time per prediction in the same timed pass (the two alternate, window by window)
    and ours over it: a busier or quieter host moves both, so the ratio is steadier than the bound's seconds."""
    if not thesis or not ours:
        return ""
    return (f"the thesis's estimator in the same timed pass {1e3 * thesis['value']:.1f} ms; "
            f"ours {ours['value'] / thesis['value']:.2f}x it")


def targets_section(params: dict, res, published: dict) -> list[str]:
    """Each target, cell by cell: ours, the bound, met or by how much not, and the 95% interval of ours minus the
    bound (whether this run can tell met from missed); for the position targets the reference
    rollouts at that step (what the rolling assumption alone, and our labels on the true state, cost there); for
    each missed one, what is left: each error source's cost alone, where the wrong labels are, the time's parts."""
    k20, rows, sure = STEPS[-1], [], []

    def row(target, cell, value, bound, higher_better, digits, refs="", left="", ci=None) -> None:
        """ci: the 95% interval of ours minus the bound (compare.json: the same simulations' bootstrap)."""
        met = value >= bound if higher_better else value <= bound
        gap = "met" if met else f"by {fmt(abs(value - bound), digits)}"
        interval, measured = "", False
        if ci is not None:  # measured: the whole interval on the side of the bound that ours is on
            lo, hi = ci
            measured = (lo >= 0 if higher_better else hi <= 0) if met else (hi < 0 if higher_better else lo > 0)
            interval = f"{fmt(value - bound, digits)} [{fmt(lo, digits)}, {fmt(hi, digits)}]{'' if measured else ' ≈'}"
        rows.append([target, cell, fmt(value, digits), fmt(bound, digits), gap, interval, refs, "" if met else left])
        sure.append((met, measured))

    def minus(s, flow, name, bound, estimator="ours"):
        c = stat(res, s, flow, name=name, estimator=estimator)
        return None if c is None else [v - bound for v in c["ci"]]

    def refs(m, k) -> str:
        r = m["reference"]
        got = [(n, r[n]["position_error"][k]) for n in ("gt_linear_rolling_spin", "gt_state_cnn_labels",
                                                        "estimate_true_horizontal_spin", "estimate_true_spin",
                                                        "estimate_true_labels")]
        return ", ".join(f"{n} {fmt(v['mean'], 2)}" for n, v in got if v)

    for s in params["grid"]["settings"]:
        for flow in params["grid"]["flows"]:
            m, t = res.eval(s, flow), res.eval(s, flow, estimator="thesis")
            if not m:
                continue
            cell, p20 = f"{s}/{flow}", m["position_error"][k20]
            by1 = m.get("step1_error_by") or {}
            ratio = stat(res, s, flow, name=f"position.{k20}", estimator="ours_over_thesis")
            if t and ratio:  # over the spheres both matched (pipeline.evaluation.COMMON)
                common = stat(res, s, flow, name=f"position.{k20}", estimator="common")
                # the bound on ours' own mean that the ratio's bound comes to (its references are over ours' spheres)
                half = HALF_OF_THESIS * common["thesis"]["value"] * p20["mean"] / common["ours"]["value"]
                row(f"pos {k20} / thesis's estimator's", cell, ratio["value"], HALF_OF_THESIS, False, 2, refs(m, k20),
                    sources_left(m, "position_error", k20, "mean", half),
                    minus(s, flow, f"position.{k20}", HALF_OF_THESIS, "ours_over_thesis"))
            ref = m["reference"][BOUND_REFERENCE]["position_error"][k20]
            if ref:
                row(f"pos {k20} (px) <= true linear state + rolling spin (stretch)", cell, p20["mean"], ref["mean"],
                    False, 2, refs(m, k20), sources_left(m, "position_error", k20, "mean", ref["mean"]),
                    minus(s, flow, f"position_minus_{BOUND_REFERENCE}.{k20}", 0.0))
            for what, name in (("position", "pos 1 (px)"), ("velocity", "vel 1 (px/frame)")):
                row(name, cell, m[f"{what}_error"]["1"]["mean"], STEP1_BOUND, False, 3,
                    refs(m, "1") if what == "position" else "",
                    "; ".join(x for x in (sources_left(m, f"{what}_error", "1", "mean", STEP1_BOUND),
                                          buffer_share(by1[what]) if what in by1 else "") if x),
                    minus(s, flow, f"{what}.1", STEP1_BOUND))
            pub = published["errors"].get(s, {}).get(flow)
            if pub:
                row(f"pos {k20} SD over windows (px) <= published", cell, p20["window_sd"], pub["position_sd"][-1],
                    False, 2, f"SD over spheres {fmt(p20['sd'], 2)}, median {fmt(p20['median'], 2)}, "
                    f"90th percentile {fmt(p20['p90'], 2)}",
                    sources_left(m, "position_error", k20, "window_sd", pub["position_sd"][-1]),
                    minus(s, flow, f"position_window_sd.{k20}", pub["position_sd"][-1]))
            bound = label_bound(s)
            row("label accuracy", cell, m["label_accuracy"], bound, True, 4, left=labels_left(m),
                ci=minus(s, flow, "label_accuracy", bound))
            row("reconstruction MSE", cell, m["recon_mse"], RECON_BOUND, False, 4,
                ci=minus(s, flow, "recon_mse", RECON_BOUND))
            row("detection mIoU", cell, m["detection"]["miou"], MIOU_BOUND, True, 4,
                ci=minus(s, flow, "detection.miou", MIOU_BOUND))
            if "inference_s" in m:
                row("time per prediction (s)", cell, m["inference_s"]["mean"], TIME_BOUND, False, 4,
                    time_beside(stat(res, s, flow, name="inference_s", estimator="thesis"),
                                stat(res, s, flow, name="inference_s")),
                    time_left(m), minus(s, flow, "inference_s", TIME_BOUND))
    if not rows:
        return []
    met = sum(m for m, _ in sure)
    return ["## Targets", "",
            f"What our estimator is held to (test split, each cell): {met} of {len(rows)} met "
            f"({sum(m and k for m, k in sure)} of them with the whole 95% interval of ours minus the bound on the "
            f"bound's side); of the {len(rows) - met} missed, {sum(k and not m for m, k in sure)} with the whole "
            "interval beyond it. ≈ marks a cell whose interval holds the bound, where this run cannot tell met from "
            "missed. The interval is the bootstrap over test simulations of compare.json (the time's: over the timed "
            "windows), paired where the bound is measured on the same windows (the stretch's reference rollout; the "
            "thesis's estimator's error, whose ratio it bounds: ours over its on the spheres both matched, "
            "\"Ours against the thesis's estimator\"; for a missed ratio, \"what is left\" holds our own mean to "
            "the bound that ratio comes to). "
            "The position rows give, at the same step, the reference rollouts of \"Where the error at step 20 comes "
            "from\": the true linear state with the rolling spin (what the rolling assumption alone costs), the "
            "true state with our labels (what our labels cost there), our state with the true horizontal spin and "
            "with the true spin (what our spin costs; the difference between the two is the spin about the vertical "
            "axis, which collisions give and a top view does not show), and our state with the true labels (what our "
            "labels cost on our state). For each missed target, \"what is left\" says what each of our error sources "
            "costs there alone: ours minus the reference rollout that puts it right (our state: the true state with "
            "our labels; our spin: our state with the true spin; our labels: our state with the true labels; the "
            "costs overlap and do not add up), and which of them, put right alone, would meet the bound; for the "
            "step-1 targets, the share of the error that the spheres colliding in the buffer carry; for the labels, "
            "where the wrong ones are; for the time, its parts. The time bound is in seconds on a shared 2-core "
            "host, whose speed drifts with what else runs on it; beside it is the thesis's estimator timed in the "
            "same pass, alternating with ours window by window, and ours over it, which that drift moves less.", "",
            table(["target", "cell", "ours", "bound", "met", "ours minus the bound [95% interval]",
                   "the reference rollouts / the tail / the same pass", "what is left"], rows), ""]


def notes_section(params: dict, res, published: dict) -> list[str]:
    worse = worse_than_thesis(params, res, published)
    behind, even = worse_than_baseline(params, res), undecided(params, res)
    return (targets_section(params, res, published) + ["## Still worse than the thesis", "",
             "Every published number (Tables 5.1-5.6) where ours (our estimator, the test split) is worse; "
             "`outside` where our 95% interval excludes the published value, `inside` where it does not (the "
             "published numbers carry their own sampling error, not given).", ""]
            + ([f"- {w}" for w in worse] or ["- nothing in these tables."])
            + ["", "## Where our estimator trails the thesis's estimator in this run", "",
               "Same windows, the spheres both matched (errors and labels), same CNN, every evaluated cell; only "
               "differences whose paired 95% interval excludes zero.", ""]
            + ([f"- {w}" for w in behind] or ["- nowhere: in no cell and no column is ours measurably worse."])
            + ["", "Where no difference was measured (the interval includes zero):", ""]
            + ([f"- {w}" for w in even] or ["- nowhere."]) + [""])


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


def verdicts(params: dict, res, verdict: str) -> list[str]:
    """Every (cell, column) of the difference table whose verdict is `verdict`."""
    notes = []
    for s, flow, kind in evaluated(params):
        for name, key, digits in COMPARED:
            d = stat(res, s, flow, kind, name=key, estimator="ours_minus_thesis")
            if d and d["verdict"] == verdict:
                notes.append(f"{s}/{flow}/{kind}: {name} {with_ci(d, digits)}")
    return notes


def worse_than_baseline(params: dict, res) -> list[str]:
    """Where our estimator is measurably worse than the thesis's, run side by side on the same windows."""
    return verdicts(params, res, "worse")


def undecided(params: dict, res) -> list[str]:
    return verdicts(params, res, "no difference measured")


def against_published(row: dict | None, published: float, higher_better: bool, what: str, digits: int) -> list[str]:
    """`what` if ours (a compare.json row) is worse than the published value, with where that value lies."""
    if not row or published is None:
        return []
    worse = row["value"] < published if higher_better else row["value"] > published
    if not worse:
        return []
    lo, hi = row["ci"]
    where = "outside" if (hi < published if higher_better else lo > published) else "inside"
    return [f"{what}: {with_ci(row, digits)} against {fmt(published, digits)} published ({where})"]


def worse_than_thesis(params: dict, res, thesis: dict) -> list[str]:
    """Every published number that ours does worse than: detection (5.1), reconstruction (5.2), label accuracy
    and time per prediction (5.3, 5.6), position and velocity errors (5.4) and their SDs (5.5)."""
    notes, f0 = [], params["grid"]["flows"][0]
    for s in params["grid"]["settings"]:
        for k, pub in thesis["detection"].get(s, {}).items():
            notes += against_published(stat(res, s, f0, name=f"detection.{k}"), pub, True, f"{s}: detection {k}", 4)
        notes += against_published(stat(res, s, f0, name="recon_mse"), thesis["recon_mse"].get(s), False,
                                   f"{s}: reconstruction MSE", 4)
        for flow in params["grid"]["flows"]:
            lab = thesis["time_label"].get(s, {}).get(flow, {}).get("label_accuracy")
            notes += against_published(stat(res, s, flow, name="label_accuracy"), lab, True,
                                       f"{s}/{flow}: label accuracy", 4)
            notes += against_published(stat(res, s, flow, name="inference_s"),
                                       thesis["time_label"].get(s, {}).get(flow, {}).get("time"), False,
                                       f"{s}/{flow}: time per prediction (s; the thesis's on a GPU)", 4)
            pub = thesis["errors"].get(s, {}).get(flow)
            for i, k in enumerate(STEPS if pub else ()):
                for what in ("position", "velocity"):
                    notes += against_published(stat(res, s, flow, name=f"{what}.{k}"), pub[what][i], False,
                                               f"{s}/{flow}: {what} error at step {k}", 2)
                    notes += against_published(stat(res, s, flow, name=f"{what}_window_sd.{k}"), pub[f"{what}_sd"][i],
                                               False, f"{s}/{flow}: {what} SD over windows at step {k}", 2)
    for key, pub in thesis["input_ablation_friction"].items():  # Table 5.6; its buffer_flow rows are 5.3's
        flow, kind = key.split("/") if "/" in key else (f0, key)
        if kind != MAIN_INPUT:
            notes += against_published(stat(res, "friction", flow, kind, name="label_accuracy"),
                                       pub["label_accuracy"], True, f"friction/{flow}/{kind}: label accuracy", 4)
            notes += against_published(stat(res, "friction", flow, kind, name="inference_s"), pub["time"], False,
                                       f"friction/{flow}/{kind}: time per prediction (s; the thesis's on a GPU)", 4)
    return notes


def error_figure(params: dict, res, key: str, ylabel: str, path: Path) -> None:
    """Figs 5.1 / 5.2: error vs future step, a panel per flow (rows) and setting (columns), each estimator's
    median with its 10-90% band and its mean as a thin line (mean ± SD bars would run below zero: the errors have
    a heavy tail); one estimator pair a panel, so that neither band hides the other's."""
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    from matplotlib.lines import Line2D
    from matplotlib.patches import Patch

    settings, flows = params["grid"]["settings"], params["grid"]["flows"]
    colours = {e: f"C{k}" for k, e in enumerate(ESTIMATORS)}
    fig, axes = plt.subplots(len(flows), len(settings), figsize=(4 * len(settings), 2.9 * len(flows) + 0.5),
                             sharex=True, sharey=True, squeeze=False)
    for row, flow in zip(axes, flows):
        for ax, s in zip(row, settings):
            for e in ESTIMATORS:
                rows = res.steps(s, flow, estimator=e)
                if not rows:
                    continue
                step, c = [r["step"] for r in rows], colours[e]
                ax.fill_between(step, [r[f"{key}_p10"] for r in rows], [r[f"{key}_p90"] for r in rows],
                                color=c, alpha=0.18, linewidth=0)
                ax.plot(step, [r[f"{key}_median"] for r in rows], color=c, linewidth=2)
                ax.plot(step, [r[f"{key}_error"] for r in rows], color=c, linewidth=0.9, linestyle="--")
            ax.set_title(f"{s}, {flow}", fontsize=10)
            ax.grid(alpha=0.3)
        row[0].set_ylabel(ylabel)
    for ax in axes[-1]:
        ax.set_xlabel("future step")
    handles = [h for e in ESTIMATORS for h in (Line2D([], [], color=colours[e], linewidth=2, label=f"{e}: median"),
                                               Line2D([], [], color=colours[e], linewidth=0.9, linestyle="--",
                                                      label=f"{e}: mean"),
                                               Patch(color=colours[e], alpha=0.18, label=f"{e}: 10-90%"))]
    fig.legend(handles=handles, loc="lower center", ncol=len(handles), fontsize=8, frameon=False)
    fig.tight_layout(rect=(0, 0.06, 1, 1))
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
