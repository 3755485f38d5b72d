"""Scoring de-animation: detection, labels, reconstruction, future error, time, and their uncertainty.

Errors follow the thesis: mean L1 of (x, y) in pixels (eq. 4.16) and of velocity in
pixels per frame (eq. 4.19) over matched spheres, at each future step 1..future;
reconstruction MSE of the recovered state rendered at t+q (eq. 4.20). Every
estimator (ours, the thesis's) is scored on the same windows in one pass. Reference
rollouts isolate the error sources: from the exact true state (the physics round
trip), from the true linear state with the rolling spin, from the true state
with the estimator's labels (`gt_state_cnn_labels`: for ours, the CNN weighed by the motion,
the size and the colour), and from the estimator's own state with each matched sphere's true
spin (`estimate_true_spin`) or only its true horizontal spin (`estimate_true_horizontal_spin`:
the spin about the vertical axis stays the estimator's, which a top view of a plain sphere cannot
see): what the estimator's spin costs, and the part of it no view from above can recover; and from
the estimator's own state with each matched sphere's true label (`estimate_true_labels`, its mass and
rolling friction): what the estimator's labels cost on its own state.

A Score is kept per simulation: every scored number is a function of per-simulation sums
(`Score.terms`), so a bootstrap over simulations (`bootstrap`) resamples whole simulations,
paired (the same draws for both estimators), in a few array operations.
"""

from __future__ import annotations

import numpy as np

from pipeline.metrics import DetectionTally, mean_l1, mean_sd, recon_mse, spread
from pipeline.physics import rolling_spin

REPORT_STEPS = (1, 5, 10, 20)
# The estimator's start state with the true angular velocity's components (state columns) of every matched sphere.
TRUE_SPINS = {"estimate_true_spin": slice(10, 13), "estimate_true_horizontal_spin": slice(10, 12)}
REFERENCES = ("gt_state", "gt_linear_rolling_spin", "gt_state_cnn_labels", *TRUE_SPINS, "estimate_true_labels")
# What each scored sphere's true motion does (`conditions`), to break the errors down by (`StepErrors.breakdown`).
SLIP_SPEED = 0.05   # m/s: the contact point's speed above which a sphere slips (a rolling one's is ~0)
COLLISION_DV = 0.3  # m/s: a change of velocity in one frame that friction cannot make (mu g / fps ~ 0.16 m/s)
START_BIN = 10      # frames: window starts are grouped by this
CONDITIONS = ("start", "slipping", "collision_buffer", "collision_horizon")
# The stretch target's bound: the true linear state rolled on with the rolling spin, on the same windows; the
# estimator's step-20 error minus its is bootstrapped with the rest (STATISTICS), so that a target's verdict
# carries the interval of the difference, not of the estimator's error alone.
BOUND_REFERENCE, BOUND_STEP = "gt_linear_rolling_spin", REPORT_STEPS[-1]
# The ratios of the first estimator's statistic to each other one's that the bootstrap also gives (the target: at
# most half the thesis's estimator's step-20 error).
RATIOS = (f"position.{REPORT_STEPS[-1]}",)
# The Score.terms entries whose differences between estimators (and ratios) the bootstrap takes over the spheres that
# every estimator matched (`Score.common`), not each one's own: an estimator that misses spheres (the thesis's
# detector: 68-85% of its misses meet nothing in the horizon, the easy ones) would otherwise be scored on harder ones.
COMMON = {**{f"{what}_{kind}.{k}": f"{what}_{kind}_common.{k}" for what in ("position", "velocity")
             for kind in ("error", "window") for k in REPORT_STEPS},
          "label_accuracy": "label_accuracy_common", "label_accuracy_cnn": "label_accuracy_cnn_common"}
HIGHER_BETTER = ("detection.accuracy", "detection.recall", "detection.precision", "detection.f1",
                 "detection.miou", "label_accuracy", "label_accuracy_cnn")


def contact_speed(states: np.ndarray, radii: np.ndarray) -> np.ndarray:
    """(n,) the speed of each sphere's contact point with the floor, v + omega x (0, 0, -r), for states (n, 13):
    zero while it rolls."""
    v, w = states[:, 7:10], states[:, 10:13]
    return np.hypot(v[:, 0] - radii * w[:, 1], v[:, 1] + radii * w[:, 0])


def conditions(states: np.ndarray, radii: np.ndarray, t: int, q: int, future: int) -> dict[str, np.ndarray]:
    """(n,) per sphere of a simulation's true states (n, T, 13), for the window starting at t: the start's bin;
    whether the sphere slips at t+q (where the rolling spin is wrong); whether it collides inside the buffer
    (frames t+1 .. t+q) or the horizon (t+q .. t+q+future)."""
    last = t + q
    hit = np.linalg.norm(np.diff(states[:, :, 7:9], axis=1), axis=-1) > COLLISION_DV  # (n, T - 1): k -> k + 1
    return {"start": np.full(len(radii), t // START_BIN * START_BIN), "slipping": contact_speed(states[:, last], radii) > SLIP_SPEED,
            "collision_buffer": hit[:, t + 1:last].any(axis=1), "collision_horizon": hit[:, last:last + future].any(axis=1)}


def by_condition(tags: dict[str, list], values: np.ndarray, summary) -> dict:
    """{condition: {value: summary(the per-sphere `values` of the spheres with it) and n}} (tags: `conditions`'
    of the same spheres, in the same order)."""
    out = {}
    for name, seen in tags.items():
        v = np.asarray(seen)
        out[name] = {str(k).lower(): {**summary(values[v == k]), "n": int((v == k).sum())} for k in np.unique(v)}
    return out


class StepErrors:
    """Per-sphere L1 errors at each future step, pooled over windows, with each sphere's `conditions`; and each
    window's error as eqs. 4.16 and 4.19 define it, the mean over its spheres, whose spread over windows is the
    thesis's SD (Table 5.5: a sample's error, not a sphere's; n = 3 spheres a window there and here)."""

    def __init__(self, future: int):
        self.pos = [[] for _ in range(future + 1)]
        self.vel = [[] for _ in range(future + 1)]
        self.window_pos = [[] for _ in range(future + 1)]
        self.window_vel = [[] for _ in range(future + 1)]
        self.tags = {name: [] for name in CONDITIONS}

    def add(self, camera, fps, states_pred, pos_true, vel_true, tags: dict[str, np.ndarray]) -> None:
        """states_pred (steps + 1, N, 13) against true pixels pos/vel (N, steps + 1, 2); tags: `conditions` (N,)."""
        if not len(pos_true):
            return  # no sphere, no window error (eq. 4.16's mean over none)
        pos = camera.project(states_pred[..., 0:3])  # (steps+1, N, 2)
        vel = camera.velocity_to_pixels(states_pred[..., 0:3], states_pred[..., 7:10], fps)
        for w in range(1, len(self.pos)):
            p, v = mean_l1(pos[w], pos_true[:, w]), mean_l1(vel[w], vel_true[:, w])
            self.pos[w] += p.tolist()
            self.vel[w] += v.tolist()
            self.window_pos[w].append(float(p.mean()))
            self.window_vel[w].append(float(v.mean()))
        for name in CONDITIONS:
            self.tags[name] += np.asarray(tags[name]).tolist()

    def merge(self, other: "StepErrors") -> None:
        for mine, theirs in ((self.pos, other.pos), (self.vel, other.vel), (self.window_pos, other.window_pos),
                             (self.window_vel, other.window_vel)):
            for w in range(len(mine)):
                mine[w] += theirs[w]
        for name in CONDITIONS:
            self.tags[name] += other.tags[name]

    def summary(self, steps=None) -> dict:
        steps = steps or range(1, len(self.pos))
        ok = bool(self.pos[1])

        def of(spheres, windows):  # the window's mean and SD beside the spheres' spread
            return {**spread(spheres), **{f"window_{k}": v for k, v in mean_sd(windows).items()}} if ok else None

        return {
            "position_error": {str(w): of(self.pos[w], self.window_pos[w]) for w in steps},
            "velocity_error": {str(w): of(self.vel[w], self.window_vel[w]) for w in steps},
        }

    def breakdown(self, step: int, what: str = "position") -> dict:
        """The position (or velocity) error at `step` for each value of each condition: {condition: {value: spread
        and n}}."""
        return by_condition(self.tags, np.asarray((self.pos if what == "position" else self.vel)[step], dtype=float),
                            spread)

    def rows(self) -> list[dict]:
        """Per-step mean, SD, median and 10th / 90th percentiles 1..future: the plot files."""
        curves = self.summary()
        out = []
        for w in range(1, len(self.pos)):
            row = {"step": w}
            for what in ("position", "velocity"):
                c = curves[f"{what}_error"][str(w)] or {}
                row.update({f"{what}_error": c.get("mean"), f"{what}_sd": c.get("sd"), f"{what}_median": c.get("median"),
                            f"{what}_p10": c.get("p10"), f"{what}_p90": c.get("p90")})
            out.append(row)
        return out


class Score:
    """One estimator's tallies over windows (one simulation's, or merged over a split)."""

    def __init__(self, future: int):
        self.tally, self.errors = DetectionTally(), StepErrors(future)
        self.refs = {name: StepErrors(future) for name in REFERENCES}
        self.label_hits, self.cnn_hits, self.recon = [], [], []
        # the same, over the spheres that every estimator scored beside it matched (COMMON)
        self.common, self.common_label_hits, self.common_cnn_hits = StepErrors(future), [], []
        # per matched sphere at t+q: |omega_xy error|, |omega_z error| (rad/s); slipping or rolling right
        self.spin_errors, self.vertical_errors, self.slip_hits = [], [], []
        self.told = []  # per matched sphere, ours: whether its buffer's motion tells the frictions apart

    def merge(self, other: "Score") -> None:
        self.tally.tp += other.tally.tp
        self.tally.fp += other.tally.fp
        self.tally.fn += other.tally.fn
        self.tally.ious += other.tally.ious
        self.errors.merge(other.errors)
        self.common.merge(other.common)
        self.common_label_hits += other.common_label_hits
        self.common_cnn_hits += other.common_cnn_hits
        for name, ref in self.refs.items():
            ref.merge(other.refs[name])
        self.label_hits += other.label_hits
        self.cnn_hits += other.cnn_hits
        self.recon += other.recon
        self.spin_errors += other.spin_errors
        self.vertical_errors += other.vertical_errors
        self.slip_hits += other.slip_hits
        self.told += other.told

    def terms(self) -> dict[str, list[float]]:
        """The sums every scored number is a function of (STATISTICS), for one simulation."""
        t = self.tally
        out = {"detection": [t.tp, t.fp, t.fn, float(np.sum(t.ious))],
               "label_accuracy": [float(np.sum(self.label_hits)), len(self.label_hits)],
               "label_accuracy_cnn": [float(np.sum(self.cnn_hits)), len(self.cnn_hits)],
               "recon_mse": [float(np.sum(self.recon)), len(self.recon)],
               "label_accuracy_common": [float(np.sum(self.common_label_hits)), len(self.common_label_hits)],
               "label_accuracy_cnn_common": [float(np.sum(self.common_cnn_hits)), len(self.common_cnn_hits)]}
        for suffix, e in (("", self.errors), ("_common", self.common)):
            for what, lists in (("position_error", e.pos), ("velocity_error", e.vel),
                                ("position_window", e.window_pos), ("velocity_window", e.window_vel)):
                for k in REPORT_STEPS:
                    x = np.asarray(lists[k], dtype=float)
                    out[f"{what}{suffix}.{k}"] = [float(x.sum()), float((x * x).sum()), x.size]
        e = self.errors
        ours, ref = (np.asarray(lists[BOUND_STEP], dtype=float) for lists in (e.pos, self.refs[BOUND_REFERENCE].pos))
        out[f"position_and_{BOUND_REFERENCE}.{BOUND_STEP}"] = [float(ours.sum()), ours.size, float(ref.sum()), ref.size]
        return out

    def metrics(self, mm_per_px: float) -> dict:
        # the labels also by whether the buffer's motion tells the frictions apart (ours: its own evidence)
        label_tags = {**self.errors.tags, "motion_tells": self.told} if self.told else self.errors.tags
        return {
            "detection": self.tally.scores(),
            "label_accuracy": float(np.mean(self.label_hits)) if self.label_hits else 0.0,
            "label_accuracy_cnn": float(np.mean(self.cnn_hits)) if self.cnn_hits else 0.0,  # the CNN alone
            "recon_mse": float(np.mean(self.recon)),
            # the spin at t+q: horizontal angular velocity error (rad/s), the vertical one's (which no frame shows:
            # a wall's or a sphere's friction leaves it, and it turns the next bounce); whether it slips (contact
            # point faster than SLIP_SPEED) or rolls, against the truth
            "spin_error": spread(self.spin_errors) if self.spin_errors else None,
            "spin_error_vertical": spread(self.vertical_errors) if self.vertical_errors else None,
            "slip_accuracy": float(np.mean(self.slip_hits)) if self.slip_hits else 0.0,
            **self.errors.summary(REPORT_STEPS),
            "windows": len(self.recon),
            "matched_spheres": len(self.label_hits),
            "mm_per_px": mm_per_px,
            "reference": {name: ref.summary(REPORT_STEPS) for name, ref in self.refs.items()},
            # where the error at the last reported step comes from: it, and each reference's, by condition
            "position_error_by": {"step": REPORT_STEPS[-1], "estimator": self.errors.breakdown(REPORT_STEPS[-1]),
                                  **{name: ref.breakdown(REPORT_STEPS[-1]) for name, ref in self.refs.items()}}
            if self.label_hits else None,
            # the step-1 targets' tail and the labels' misses by the same conditions
            "step1_error_by": {what: self.errors.breakdown(1, what) for what in ("position", "velocity")}
            if self.label_hits else None,
            "label_accuracy_by": by_condition(label_tags, np.asarray(self.label_hits, dtype=float),
                                              lambda x: {"accuracy": float(x.mean())})
            if self.label_hits else None,
        }


def _ratio(num, den):
    return np.divide(num, den, out=np.zeros_like(num, dtype=float), where=den > 0)


def _detection(key: str):
    def stat(s):  # s (..., 4): TP, FP, FN, summed IoU of the true positives
        tp, fp, fn, iou = np.moveaxis(s, -1, 0)
        return {"accuracy": _ratio(tp, tp + fp + fn), "recall": _ratio(tp, tp + fn), "precision": _ratio(tp, tp + fp),
                "f1": _ratio(2 * tp, 2 * tp + fp + fn), "miou": _ratio(iou, tp)}[key]
    return stat


def _mean(s):
    return _ratio(s[..., 0], s[..., -1])


def _minus_reference(s):  # s (..., 4): the estimator's error sum and count, the reference's
    return _ratio(s[..., 0], s[..., 1]) - _ratio(s[..., 2], s[..., 3])


def _sd(s):
    n = np.maximum(s[..., 2], 1)
    return np.sqrt(np.maximum(s[..., 1] / n - (s[..., 0] / n) ** 2, 0.0))


# name -> (the Score.terms entry it reads, the function of its summed terms)
STATISTICS = {**{f"detection.{k}": ("detection", _detection(k)) for k in ("accuracy", "recall", "precision", "f1", "miou")},
              "label_accuracy": ("label_accuracy", _mean), "label_accuracy_cnn": ("label_accuracy_cnn", _mean),
              "recon_mse": ("recon_mse", _mean),
              **{f"{what}.{k}": (f"{what}_error.{k}", _mean) for what in ("position", "velocity") for k in REPORT_STEPS},
              **{f"{what}_sd.{k}": (f"{what}_error.{k}", _sd) for what in ("position", "velocity") for k in REPORT_STEPS},
              # eq. 4.16's window errors: the SD the thesis reports (Table 5.5)
              **{f"{what}_window_sd.{k}": (f"{what}_window.{k}", _sd) for what in ("position", "velocity")
                 for k in REPORT_STEPS},
              # ours minus the stretch target's bound, the same windows
              f"position_minus_{BOUND_REFERENCE}.{BOUND_STEP}": (f"position_and_{BOUND_REFERENCE}.{BOUND_STEP}",
                                                                 _minus_reference)}


def _weights(n: int, draws: int, seed: int) -> np.ndarray:
    """(draws, n) multinomial counts: each row one resample of the n units with replacement."""
    return np.random.default_rng(seed).multinomial(n, np.full(n, 1.0 / n), size=draws).astype(float)


def _interval(draws: np.ndarray, level: float) -> list[float]:
    return np.percentile(draws, [100 * (1 - level) / 2, 100 * (1 + level) / 2]).tolist()


def _difference(value: float, draws: np.ndarray, level: float, higher_better: bool) -> dict:
    """A difference with its interval and the verdict: better or worse only where the interval excludes zero."""
    ci = _interval(draws, level)
    verdict = "no difference measured"
    if ci[0] > 0 or ci[1] < 0:
        verdict = "better" if (ci[0] > 0) == higher_better else "worse"
    return {"value": value, "ci": ci, "verdict": verdict}


def bootstrap(terms: dict[str, list[dict]], draws: int, seed: int, level: float = 0.95, common: bool = True) -> dict:
    """Paired bootstrap over simulations: terms {estimator: [Score.terms() of each simulation]} (the same
    simulations in the same order for every estimator). For every statistic: each estimator's value and
    its `level` interval, and for the first estimator against each other one the difference with its
    interval and a verdict (`<first>_minus_<other>`): `better` or `worse` (for an SD `smaller` or `larger`)
    only where the interval excludes zero, else `no difference measured`; for the RATIOS also their ratio with its
    interval (`<first>_over_<other>`). A statistic of the COMMON terms takes its differences and ratios over the
    spheres every estimator matched, and gives each estimator's value there and their number (`common`); common
    False: over each one's own matched spheres (to pair terms of separate runs, whose common spheres differ)."""
    names = list(terms)
    weights = _weights(len(terms[names[0]]), draws, seed)  # (B, S)
    sums = {name: {key: np.array([t[key] for t in terms[name]], dtype=float) for key in terms[name][0]}
            for name in names}  # (S, K) per Score.terms entry
    resampled = {name: {key: weights @ per_sim for key, per_sim in sums[name].items()} for name in names}

    def value_and_draws(key, fn):
        return ({name: float(fn(sums[name][key].sum(0))) for name in names},
                {name: fn(resampled[name][key]) for name in names})

    out = {}
    for stat, (key, fn) in STATISTICS.items():
        values, draws_of = value_and_draws(key, fn)
        row = {name: {"value": values[name], "ci": _interval(draws_of[name], level)} for name in names}
        if common and key in COMMON:
            values, draws_of = value_and_draws(COMMON[key], fn)
            row["common"] = {**{name: {"value": values[name], "ci": _interval(draws_of[name], level)} for name in names},
                             "spheres": int(sums[names[0]]["label_accuracy_common"].sum(0)[-1])}
        for other in names[1:]:
            diff = _difference(values[names[0]] - values[other], draws_of[names[0]] - draws_of[other], level,
                               stat in HIGHER_BETTER)
            if stat.split(".")[0].endswith("_sd"):
                diff["verdict"] = {"better": "smaller", "worse": "larger"}.get(diff["verdict"], diff["verdict"])
            row[f"{names[0]}_minus_{other}"] = diff
            if stat in RATIOS:
                row[f"{names[0]}_over_{other}"] = {"value": float(_ratio(np.asarray(values[names[0]]),
                                                                         np.asarray(values[other]))),
                                                   "ci": _interval(_ratio(draws_of[names[0]], draws_of[other]), level)}
        out[stat] = row
    return out


def timing(timed: dict[str, list], draws: int, seed: int, level: float = 0.95) -> dict:
    """Time per prediction from the timed pass ({estimator: [Prediction]}, the same windows): mean, SD, the
    breakdown, and the paired bootstrap over windows of the first estimator against each other one."""
    names = list(timed)
    elapsed = {name: np.array([p.elapsed for p in preds]) for name, preds in timed.items()}
    n = len(elapsed[names[0]])
    weights = _weights(n, draws, seed) / n
    out = {name: {**mean_sd(elapsed[name]), "ci": _interval(weights @ elapsed[name], level), "windows": n,
                  "breakdown": {k: float(np.mean([p.timings[k] for p in timed[name]])) for k in timed[name][0].timings}}
           for name in names}
    for other in names[1:]:
        out[f"{names[0]}_minus_{other}"] = _difference(float(elapsed[names[0]].mean() - elapsed[other].mean()),
                                                       weights @ (elapsed[names[0]] - elapsed[other]), level, False)
    return out


def score_window(scores: dict[str, Score], deanimators: dict, sim, frames: dict, t: int, q: int, future: int) -> None:
    """Every estimator de-animates the window of `sim` (a pipeline.dataset.Simulation) that starts at t, from
    its raw frames (index -> RGB), and is scored against the truth; the reference rollouts beside it."""
    cam, fps, last = sim.camera, sim.fps, t + q
    pos_px, vel_px = sim.positions_px(), sim.velocities_px()
    radii = np.array([b.radius for b in sim.balls])
    radii_px = cam.sphere_radius_px(radii[:, None], sim.states[:, :, 2])
    buffer = [frames[t + 1 + i] for i in range(q)]
    future_px = slice(last, last + future + 1)
    true = sim.states[:, last]
    exact = (true[:, 0:3], true[:, 7:10], true[:, 10:13], true[:, 3:7])
    flat = np.column_stack([true[:, 0:2], radii])
    linear = (flat, true[:, 7:10] * [1, 1, 0], rolling_spin(true[:, 7:10] * [1, 1, 0], radii), None)
    tags = conditions(sim.states, radii, t, q, future)
    first = next(iter(deanimators.values()))
    shared = {ref: first.rollout(sim.balls, *start[:3], future, orientations=start[3])[0]  # estimator-free
              for ref, start in (("gt_state", exact), ("gt_linear_rolling_spin", linear))}
    true_labels = np.array([b.label for b in sim.balls], dtype=int)
    matches = {}  # estimator: (its prediction, true sphere indices g matched, its spheres k matched to them)
    for name, deanimator in deanimators.items():
        score = scores[name]
        pred = deanimator.predict(buffer, future, first=t + 1)
        pairs = score.tally.add(np.column_stack([pos_px[:, last], radii_px[:, last]]), pred.circles[-1])
        g, k = (np.array([p[i] for p in pairs], dtype=int) for i in (0, 1))
        matches[name] = pred, g, k
        if pairs:
            matched = {name: v[g] for name, v in tags.items()}
            score.errors.add(cam, fps, pred.states[:, k], pos_px[g, future_px], vel_px[g, future_px], matched)
            score.label_hits += (pred.labels[k] == true_labels[g]).tolist()
            score.cnn_hits += (pred.cnn_labels[k] == true_labels[g]).tolist()
            if pred.told is not None:
                score.told += pred.told[k].tolist()
            spin, spin_true = pred.states[0, k, 10:12], true[g, 10:12]
            score.spin_errors += np.linalg.norm(spin - spin_true, axis=1).tolist()
            score.vertical_errors += np.abs(pred.states[0, k, 12] - true[g, 12]).tolist()
            slips = contact_speed(pred.states[0, k], radii[g]) > SLIP_SPEED
            score.slip_hits += (slips == tags["slipping"][g]).tolist()  # the truth: `conditions`' tag at t+q
            for ref, axes in TRUE_SPINS.items():  # scored as the estimator is, on its matched spheres
                start = pred.states[0].copy()
                start[k, axes] = true[g, axes]
                states = deanimator.rollout(pred.balls, start[:, 0:3], start[:, 7:10], start[:, 10:13], future)[0]
                score.refs[ref].add(cam, fps, states[:, k], pos_px[g, future_px], vel_px[g, future_px], matched)
            truth = list(pred.balls)
            for i, j in zip(g, k):
                truth[j] = deanimator.relabel(truth[j], sim.balls[i].label)
            start = pred.states[0]
            # every label right: the estimator's own rollout, not run again
            states = pred.states if truth == list(pred.balls) else deanimator.rollout(
                truth, start[:, 0:3], start[:, 7:10], start[:, 10:13], future)[0]
            score.refs["estimate_true_labels"].add(cam, fps, states[:, k], pos_px[g, future_px], vel_px[g, future_px],
                                                   matched)
        score.recon.append(recon_mse(frames[last], deanimator.render(pred, [0])[0]))
        predicted = {int(g): int(pred.labels[k]) for g, k, _ in pairs}  # the estimator's labels
        relabelled = [deanimator.relabel(b, predicted[i]) if i in predicted else b for i, b in enumerate(sim.balls)]
        # every label right: the same rollout as gt_state's (a world is deterministic), not run again
        same = relabelled == list(sim.balls)
        rolled = {**shared, "gt_state_cnn_labels": shared["gt_state"] if same else
                  first.rollout(relabelled, *exact[:3], future, orientations=exact[3])[0]}
        for ref, states in rolled.items():
            score.refs[ref].add(cam, fps, states, pos_px[:, future_px], vel_px[:, future_px], tags)
    common = np.arange(len(sim.balls))
    for _, g, _ in matches.values():
        common = np.intersect1d(common, g)
    for name, (pred, g, k) in matches.items():  # each estimator again, on the true spheres every one matched
        keep = np.isin(g, common)
        g, k = g[keep], k[keep]
        scores[name].common.add(cam, fps, pred.states[:, k], pos_px[g, future_px], vel_px[g, future_px],
                                {c: v[g] for c, v in tags.items()})
        scores[name].common_label_hits += (pred.labels[k] == true_labels[g]).tolist()
        scores[name].common_cnn_hits += (pred.cnn_labels[k] == true_labels[g]).tolist()


def timed_predictions(deanimators: dict, buffers: list[tuple[list[np.ndarray], int]], future: int) -> dict[str, list]:
    """{estimator: [Prediction]} for each (buffer, its first frame's index), the estimators alternating, after one warm-up call each
    (first calls allocate: oneDNN, OpenCV): the steady-state time per prediction, measured apart from the
    scoring so that nothing else competes for the cores."""
    for deanimator in deanimators.values():
        deanimator.predict(buffers[0][0], future, first=buffers[0][1])
    out = {name: [] for name in deanimators}
    for buffer, first in buffers:
        for name, deanimator in deanimators.items():
            out[name].append(deanimator.predict(buffer, future, first=first))
    return out
