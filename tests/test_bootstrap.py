"""The uncertainty of every scored number: per-simulation sums, the paired bootstrap over simulations."""

import numpy as np

from pipeline.deanimate import Prediction
from pipeline.evaluation import BOUND_REFERENCE, Score, bootstrap, timing
from pipeline.metrics import mean_sd
from pipeline.report import rule_picks


def simulated_scores(rng, shift=0.0, sims=30):
    """Per-simulation Scores of an estimator whose position errors are `shift` px above a common baseline."""
    scores = []
    for s in range(sims):
        score = Score(20)
        n = int(rng.integers(2, 5))
        score.tally.tp, score.tally.fn, score.tally.fp = n, 3 - n if n < 3 else 0, int(rng.integers(0, 2))
        score.tally.ious = rng.uniform(0.9, 1.0, n).tolist()
        score.label_hits = (rng.random(n) < 0.8).tolist()
        score.cnn_hits = (rng.random(n) < 0.6).tolist()
        score.recon = rng.uniform(0.001, 0.003, 2).tolist()
        for w in range(1, 21):
            base = rng.gamma(2.0, w / 4, n)
            score.errors.pos[w] = (base + shift).tolist()
            score.errors.vel[w] = (base / 10).tolist()
            score.errors.window_pos[w] = [float(np.mean(base + shift))]  # the simulation's spheres: one window
            score.errors.window_vel[w] = [float(np.mean(base / 10))]
        common(score)
        scores.append(score)
    return scores


def common(score, keep=None):
    """The Score's spheres (`keep`: those indices of each step's list; None: all) as those every estimator matched."""
    e, c = score.errors, score.common
    for mine, theirs in ((e.pos, c.pos), (e.vel, c.vel)):
        for w in range(1, len(mine)):
            theirs[w] = [x for i, x in enumerate(mine[w]) if keep is None or i in keep]
    for w in range(1, len(e.pos)):
        c.window_pos[w], c.window_vel[w] = [float(np.mean(c.pos[w]))], [float(np.mean(c.vel[w]))]
    score.common_label_hits = [x for i, x in enumerate(score.label_hits) if keep is None or i in keep]
    score.common_cnn_hits = [x for i, x in enumerate(score.cnn_hits) if keep is None or i in keep]


def merged(scores):
    total = Score(20)
    for score in scores:
        total.merge(score)
    return total


def test_values_are_the_pooled_numbers_of_the_merged_score():
    scores = simulated_scores(np.random.default_rng(0))
    out = bootstrap({"ours": [s.terms() for s in scores], "thesis": [s.terms() for s in scores]}, 200, 1)
    m = merged(scores).metrics(1.0)
    for key in ("accuracy", "recall", "precision", "f1", "miou"):
        assert np.isclose(out[f"detection.{key}"]["ours"]["value"], m["detection"][key])
    assert np.isclose(out["label_accuracy"]["ours"]["value"], m["label_accuracy"])
    assert np.isclose(out["label_accuracy_cnn"]["ours"]["value"], m["label_accuracy_cnn"])
    assert np.isclose(out["recon_mse"]["ours"]["value"], m["recon_mse"])
    for k in ("1", "5", "10", "20"):
        assert np.isclose(out[f"position.{k}"]["ours"]["value"], m["position_error"][k]["mean"])
        assert np.isclose(out[f"position_sd.{k}"]["ours"]["value"], m["position_error"][k]["sd"])
        assert np.isclose(out[f"position_window_sd.{k}"]["ours"]["value"], m["position_error"][k]["window_sd"])
        assert np.isclose(out[f"velocity_window_sd.{k}"]["ours"]["value"], m["velocity_error"][k]["window_sd"])
        assert np.isclose(out[f"velocity.{k}"]["ours"]["value"], m["velocity_error"][k]["mean"])
        lo, hi = out[f"position.{k}"]["ours"]["ci"]
        assert lo < m["position_error"][k]["mean"] < hi


def test_the_same_estimator_twice_differs_by_exactly_nothing():
    terms = [s.terms() for s in simulated_scores(np.random.default_rng(1))]
    out = bootstrap({"ours": terms, "thesis": terms}, 300, 2)
    for row in out.values():
        diff = row["ours_minus_thesis"]
        assert diff["value"] == 0 and diff["ci"] == [0, 0] and diff["verdict"] == "no difference measured"


def test_a_shift_is_called_only_where_the_interval_excludes_zero():
    rng = np.random.default_rng(2)
    base = simulated_scores(np.random.default_rng(3))
    worse = simulated_scores(np.random.default_rng(3), shift=1.0)  # the same draws, 1 px more at every step
    out = bootstrap({"ours": [s.terms() for s in base], "thesis": [s.terms() for s in worse]}, 500, 4)
    for k in ("1", "20"):
        d = out[f"position.{k}"]["ours_minus_thesis"]
        assert np.isclose(d["value"], -1.0) and d["verdict"] == "better" and d["ci"][1] < 0
    # an independent estimator of the same quality: noise only, and the interval says so
    other = simulated_scores(rng)
    out = bootstrap({"ours": [s.terms() for s in base], "thesis": [s.terms() for s in other]}, 500, 4)
    assert out["label_accuracy"]["ours_minus_thesis"]["verdict"] == "no difference measured"
    assert out["label_accuracy"]["ours_minus_thesis"]["ci"][0] < 0 < out["label_accuracy"]["ours_minus_thesis"]["ci"][1]


def test_the_targets_bound_and_ratio_are_bootstrapped_on_the_same_simulations():
    """The stretch target's bound is a reference rollout on the same windows: ours minus it is resampled with ours
    (1 px above it in every simulation: exactly 1 in every resample); and ours over the thesis's estimator's."""
    base = simulated_scores(np.random.default_rng(3))
    worse = simulated_scores(np.random.default_rng(3), shift=1.0)
    for b, w in zip(base, worse):
        w.refs[BOUND_REFERENCE].pos[20] = list(b.errors.pos[20])
    out = bootstrap({"ours": [s.terms() for s in worse], "thesis": [s.terms() for s in base]}, 500, 4)
    gap = out[f"position_minus_{BOUND_REFERENCE}.20"]["ours"]
    assert np.isclose(gap["value"], 1.0) and np.allclose(gap["ci"], 1.0)
    ratio, (ours, thesis) = out["position.20"]["ours_over_thesis"], (merged(x).metrics(1.0) for x in (worse, base))
    assert np.isclose(ratio["value"], ours["position_error"]["20"]["mean"] / thesis["position_error"]["20"]["mean"])
    assert 1.0 < ratio["ci"][0] < ratio["value"] < ratio["ci"][1]
    assert "ours_over_thesis" not in out["position.1"]


def test_the_difference_and_the_ratio_are_over_the_spheres_both_matched():
    """An estimator that misses a simulation's easiest sphere is scored on the harder ones: its own mean is above
    ours however good it is. The differences and the ratio take both over the spheres both matched (`common`), each
    estimator's own value stays over its own spheres; the pairing over separate runs (common False) takes the own."""
    rng = np.random.default_rng(8)
    ours, thesis = simulated_scores(rng), []
    for score in ours:
        other = Score(20)
        easiest = int(np.argmin(score.errors.pos[20]))
        keep = [i for i in range(len(score.errors.pos[20])) if i != easiest]
        for mine, theirs in ((score.errors.pos, other.errors.pos), (score.errors.vel, other.errors.vel)):
            for w in range(1, 21):
                theirs[w] = [mine[w][i] for i in keep]  # the same error on every sphere it matched
        for w in range(1, 21):
            other.errors.window_pos[w], other.errors.window_vel[w] = ([float(np.mean(other.errors.pos[w]))],
                                                                      [float(np.mean(other.errors.vel[w]))])
        other.label_hits = [score.label_hits[i] for i in keep]
        other.cnn_hits = [score.cnn_hits[i] for i in keep]
        common(other)
        common(score, keep)
        thesis.append(other)
    terms = {"ours": [s.terms() for s in ours], "thesis": [s.terms() for s in thesis]}
    out = bootstrap(terms, 300, 9)
    own = bootstrap(terms, 300, 9, common=False)
    for stat in ("position.20", "velocity.5", "position_window_sd.20", "label_accuracy"):
        row = out[stat]
        assert row["ours_minus_thesis"]["value"] == 0 and row["ours_minus_thesis"]["ci"] == [0, 0]
        assert row["ours"]["value"] == own[stat]["ours"]["value"] != row["common"]["ours"]["value"]
        assert row["common"]["ours"]["value"] == row["common"]["thesis"]["value"]
        assert row["common"]["spheres"] == sum(len(s.common_label_hits) for s in ours)
    assert out["position.20"]["ours_over_thesis"]["value"] == 1.0
    assert own["position.20"]["ours_minus_thesis"]["value"] < 0 and "common" not in own["position.20"]
    assert "common" not in out["recon_mse"] and "common" not in out["detection.f1"]


def test_the_bootstrap_is_seeded():
    terms = {"ours": [s.terms() for s in simulated_scores(np.random.default_rng(5))],
             "thesis": [s.terms() for s in simulated_scores(np.random.default_rng(6))]}
    assert bootstrap(terms, 100, 7) == bootstrap(terms, 100, 7)
    assert bootstrap(terms, 100, 7) != bootstrap(terms, 100, 8)


def test_timing_is_paired_over_the_timed_windows():
    def pred(elapsed):
        return Prediction(*([None] * 8), timings={"flow": elapsed / 2, "detection": 0.0, "cnn": elapsed / 2,
                                                  "physics": 0.0}, elapsed=elapsed)
    rng = np.random.default_rng(8)
    slow = rng.uniform(0.05, 0.15, 24)  # windows differ a lot; ours is 10 ms faster on each
    out = timing({"ours": [pred(t - 0.01) for t in slow], "thesis": [pred(t) for t in slow]}, 400, 9)
    assert out["ours"]["mean"] == mean_sd(slow - 0.01)["mean"] and out["ours"]["windows"] == 24
    assert np.isclose(out["ours_minus_thesis"]["value"], -0.01) and out["ours_minus_thesis"]["verdict"] == "better"
    assert np.isclose(out["ours"]["breakdown"]["flow"], np.mean(slow - 0.01) / 2)


def test_the_rule_switches_only_to_a_value_better_at_step_20(params, environ_kept):
    """experiments.choices.paired on a sweep's per-simulation terms, then pipeline.report.rule_picks: a value
    that is better at step 20 only by noise, or better at step 1 alone, leaves the configured one in place."""
    from experiments.choices import paired  # it pins the CPU in os.environ as it loads (environ_kept)

    def shifted(shift, steps=range(1, 21)):
        scores = simulated_scores(np.random.default_rng(3))  # the same draws for every value
        for score in scores:
            for w in steps:
                score.errors.pos[w] = [e + shift for e in score.errors.pos[w]]
                score.errors.window_pos[w] = [e + shift for e in score.errors.window_pos[w]]
        return [s.terms() for s in scores]

    noise = [s.terms() for s in simulated_scores(np.random.default_rng(11))]  # another draw: no shift
    sweep = {"configured": shifted(0.0), "worse": shifted(1.0), "noise": noise, "step 1 only": shifted(-1.0, [1])}
    diffs = paired(sweep, "configured", params, "rule")
    assert set(diffs) == {"worse", "noise", "step 1 only"}
    assert diffs["step 1 only"]["position.1"]["verdict"] == "better"
    assert diffs["noise"]["position.20"]["verdict"] == "no difference measured"
    assert rule_picks(diffs) is None
    sweep.update({"better": shifted(-1.0), "best": shifted(-2.0)})
    diffs = paired(sweep, "configured", params, "rule")
    assert diffs["better"]["position.20"]["verdict"] == "better" and rule_picks(diffs) == "best"
