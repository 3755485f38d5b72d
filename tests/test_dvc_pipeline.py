"""The whole pipeline: `dvc exp run -S profile=smoke` in a temporary copy (real DVC, Hydra, stages)."""

import json
import subprocess

import numpy as np
import pandas as pd
import pytest
import yaml

from pipeline.dataset import load_simulation, sim_dirs
from pipeline.flow import load_flow
from stages.proposals import PROPOSAL_COLUMNS
from tests.conftest import composed, stage_env, working_copy

SMOKE = composed(["profile=smoke"])


def dvc(*args, cwd):
    result = subprocess.run(["dvc", *args], cwd=cwd, env=stage_env(), capture_output=True, text=True)
    assert result.returncode == 0, result.stdout[-3000:] + result.stderr[-3000:]
    return result.stdout


@pytest.fixture(scope="module")
def repo(smoke_repo):
    return smoke_repo


def test_hydra_composes_the_profile_into_params(repo):
    assert yaml.safe_load((repo / "params.yaml").read_text()) == SMOKE


def test_generate_outputs(repo):
    for setting in SMOKE["grid"]["settings"]:
        for split, n in SMOKE["generate"]["sims"].items():
            sims = sim_dirs(repo / "data" / "sims" / setting / split)
            assert len(sims) == n
        sim = load_simulation(sims[0])
        assert sim.info["setting"] == setting and sim.frames.shape[1:3] == (128, 128)


def test_flow_proposals_models_metrics(repo):
    for setting in SMOKE["grid"]["settings"]:
        for flow in SMOKE["grid"]["flows"]:
            npz = load_flow(repo / "data" / "flow" / setting / flow / "val" / "sim-00000.npz")
            assert npz["forward"].dtype == np.float16 and npz["forward"].shape[1:] == (128, 128, 2)
            epe = json.loads((repo / "metrics" / "flow" / setting / f"{flow}.json").read_text())["flow_epe"]
            assert set(epe) == {"val"} and set(epe["val"]) == {"mask", "frame"}
            pm = json.loads((repo / "metrics" / "proposals" / setting / f"{flow}.json").read_text())
            assert set(pm) == {"val"} and set(pm["val"]) == {"ours", "thesis"}
            table = pd.read_parquet(repo / "data" / "proposals" / setting / flow / "val.parquet")
            assert list(table.columns) == list(PROPOSAL_COLUMNS) and set(table["detector"]) == {"ours", "thesis"}
            # train holds no backward flows (flow.backward_splits), so only our detector's proposals
            other = pd.read_parquet(repo / "data" / "proposals" / setting / flow / "train.parquet")
            assert set(other["detector"]) == {"ours"} and other["vx_flow"].isna().all()
            assert load_flow(repo / "data" / "flow" / setting / flow / "train" / "sim-00000.npz")["backward"].shape[0] == 0
            # the evaluate stage computes its own flows from the test frames: the flow stage stores none
            assert not (repo / "data" / "flow" / setting / flow / "test").exists()
            assert not (repo / "data" / "proposals" / setting / flow / "test.parquet").exists()
            assert (repo / "models" / setting / flow / "buffer_flow" / "model.pt").is_file()
            cell = repo / "metrics" / setting / flow / "buffer_flow"
            for estimator in ("ours", "thesis"):
                m = json.loads((cell / f"{estimator}.json").read_text())
                assert set(m) >= {"detection", "label_accuracy", "label_accuracy_cnn", "recon_mse", "position_error",
                                  "velocity_error", "inference_s", "reference", "label_accuracy_by", "step1_error_by"}
                assert set(m["position_error"]) == {"1", "5", "10", "20"}
                assert {"mean", "sd", "median", "p90", "window_mean", "window_sd"} <= set(m["position_error"]["20"])
                assert set(m["inference_s"]["breakdown"]) == {"flow", "detection", "cnn", "physics"}
                val = json.loads((cell / "val" / f"{estimator}.json").read_text())
                assert "inference_s" not in val and val["flow_epe"] == epe["val"] and val["windows"] == SMOKE["generate"]["sims"]["val"] * SMOKE["flow"]["windows"]["val"]
            for split_dir in (cell, cell / "val"):  # the paired bootstrap: both estimators, their difference
                diff = json.loads((split_dir / "compare.json").read_text())["position.20"]["ours_minus_thesis"]
                assert diff["ci"][0] <= diff["ci"][1] and diff["verdict"] in ("better", "worse", "no difference measured")
            head = json.loads((cell / "headline.json").read_text())
            assert set(head) == {"val", "test"} and "time_ms" in head["test"]["ours"]
    for kind in SMOKE["grid"]["ablation"]["inputs"] + SMOKE["grid"]["variants"]["inputs"]:
        assert (repo / "metrics" / "friction" / "farneback" / kind / "ours.json").is_file()
    assert (repo / "dvclive" / "mass" / "farneback" / "buffer_flow" / "plots" / "metrics" / "train" / "loss.tsv").is_file()


def test_report(repo):
    text = (repo / "reports" / "README.md").read_text()
    for heading in ("Table 5.1", "Table 5.2", "Table 5.3", "Tables 5.4 and 5.5", "Table 5.6", "end-point error",
                    "Targets", "Still worse than the thesis", "Where our estimator trails the thesis's estimator",
                    "Ours against the thesis's estimator", "Validation beside test", "How choices were made"):
        assert heading in text
    for name in ("position_error.png", "velocity_error.png", "qualitative.png", "rollout_mass.gif"):
        assert (repo / "reports" / "figures" / name).stat().st_size > 1000
    # the targets table: ours as the metrics hold it, and "met" exactly where ours is on the bound's side
    section = text.split("## Targets")[1].split("## Still worse")[0]
    rows = [[c.strip() for c in line.strip("|").split("|")] for line in section.splitlines() if line.startswith("| ")][2:]
    setting, flow = SMOKE["grid"]["settings"][0], SMOKE["grid"]["flows"][0]
    ours = json.loads((repo / "metrics" / setting / flow / "buffer_flow" / "ours.json").read_text())
    miou = next(r for r in rows if r[0] == "detection mIoU" and r[1] == f"{setting}/{flow}")
    assert float(miou[2]) == round(ours["detection"]["miou"], 4)
    # the time beside the thesis's estimator's of the same timed pass, and ours over it
    took = json.loads((repo / "metrics" / setting / flow / "buffer_flow" / "compare.json").read_text())["inference_s"]
    time = next(r for r in rows if r[0] == "time per prediction (s)" and r[1] == f"{setting}/{flow}")
    assert time[6] == (f"the thesis's estimator in the same timed pass {1e3 * took['thesis']['value']:.1f} ms; "
                       f"ours {took['ours']['value'] / took['thesis']['value']:.2f}x it")
    assert {r[1] for r in rows} == {f"{s}/{f}" for s in SMOKE["grid"]["settings"] for f in SMOKE["grid"]["flows"]}
    for target, _, value, bound, met, interval, _, left in rows:
        higher = target in ("label accuracy", "detection mIoU")
        if value != bound:
            assert (met == "met") == ((float(value) > float(bound)) == higher), (target, value, bound, met)
        # ours minus the bound with its interval; unmarked only where the whole interval is on ours' side of it
        # (compared as printed, rounded: an end at 0.00 may lie on either side)
        lo, hi = (float(x) for x in interval.split("[")[1].split("]")[0].split(","))
        assert lo <= hi
        if not interval.endswith("≈"):
            assert (lo >= 0 if higher else hi <= 0) if met == "met" else (hi <= 0 if higher else lo >= 0), (target, interval)
        # what is left: said for every missed target that has its sources, never for a met one
        sourced = not target.startswith(("reconstruction", "detection"))
        assert bool(left) == (met != "met" and sourced), (target, met, left)


def test_second_repro_runs_nothing(repo):
    assert "Running stage" not in dvc("repro", cwd=repo)


def test_retrained_spynet_is_the_same_spynet(repo):
    """Seeded from params alone, initial weights included: a forced rerun changes no output, so nothing after it reruns."""
    dvc("repro", "--force", "--single-item", "train_spynet", cwd=repo)
    assert json.loads(dvc("status", "--json", cwd=repo)) == {}
    summary = json.loads((repo / "models" / "spynet" / "train.json").read_text())
    levels = summary["levels"]
    assert [lv["iterations"] for lv in levels] == SMOKE["flow"]["spynet"]["train"]["iterations"]
    assert all(lv["loss"] > 0 and lv["coarser_flow_alone"] > 0 for lv in levels)
    # it runs from the coarsest level that learned (flow.spynet.train.skip_unlearned), as its checkpoint says
    from pipeline.spynet import learned_levels, load_checkpoint
    learned = learned_levels(levels)
    assert summary["first"] == (learned[0] if learned else 0) == load_checkpoint(repo / "models/spynet/model.pt").first


def test_changing_lr_touches_only_train_evaluate_report(repo, tmp_path):
    repo = working_copy(repo, tmp_path / "repo")
    subprocess.run(["git", "add", "-A"], cwd=repo, check=True, capture_output=True)
    subprocess.run(["git", "-c", "user.name=t", "-c", "user.email=t@t", "commit", "-qm", "smoke"], cwd=repo,
                   check=True, capture_output=True)
    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["train"]["lr"] = 0.05
    (repo / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    status = json.loads(dvc("status", "--json", cwd=repo))
    changed = {name.split("@")[0] for name in status}
    # Only the stages that read `train` are out of date; evaluate and report follow from their outputs.
    assert changed == {"train", "train_ablation", "train_variants"}, changed
    # Rerun one branch of the grid; metrics diff shows what moved.
    dvc("repro", "--single-item", "train@mass-farneback-buffer_flow",
        "evaluate@mass-farneback-buffer_flow", cwd=repo)
    diff = json.loads(dvc("metrics", "diff", "--json", cwd=repo))
    # by default the headline files (and DVCLive's summaries), not the full ones ...
    assert "metrics/mass/farneback/buffer_flow/headline.json" in diff, diff
    assert not any(path.endswith(("ours.json", "thesis.json", "compare.json")) for path in diff), diff
    # ... which are one target away
    full = "metrics/mass/farneback/buffer_flow/ours.json"
    assert full in json.loads(dvc("metrics", "diff", "--json", "--targets", full, cwd=repo))


def without_timing(value):
    """A metrics file's content less the time per prediction (the one part that differs run to run)."""
    if isinstance(value, dict):
        return {k: without_timing(v) for k, v in value.items() if k not in ("inference_s", "time_ms")}
    return value


def test_evaluate_scores_the_same_on_one_worker(repo, tmp_path):
    """The workers score whole simulations; one process gives every number (and interval) the same, timing aside."""
    cell = repo / "metrics" / "mass" / "farneback" / "buffer_flow"
    before = {p: p.read_bytes() for p in sorted(cell.rglob("*")) if p.is_file()}
    params = yaml.safe_load((repo / "params.yaml").read_text())
    params["parallel"]["n_jobs"] = 1
    (tmp_path / "params.yaml").write_text(yaml.safe_dump(params, sort_keys=False))
    try:
        result = subprocess.run(["python", "-m", "stages", "evaluate", "--setting", "mass", "--flow", "farneback",
                                 "--input", "buffer_flow", "--params", str(tmp_path / "params.yaml")],
                                cwd=repo, env=stage_env(), capture_output=True, text=True)
        assert result.returncode == 0, result.stderr[-3000:]
        for path, old in before.items():
            if path.suffix == ".json":
                assert without_timing(json.loads(path.read_text())) == without_timing(json.loads(old)), path
            else:
                assert path.read_bytes() == old, path
    finally:
        for path, old in before.items():
            path.write_bytes(old)


def test_ours_scores_the_same_without_the_thesis_beside_it(repo, monkeypatch, environ_kept):
    """experiments.choices scores ours alone where it reads ours alone: every sum and metric as beside the
    thesis's estimator, but the sums over the spheres both matched (alone: its own)."""
    from pipeline.evaluation import COMMON
    from stages.evaluate import evaluate_split

    monkeypatch.chdir(repo)
    params = yaml.safe_load((repo / "params.yaml").read_text())
    both, _, mm, both_terms = evaluate_split(params, "friction", "farneback", "buffer_flow", "val", progress=False)
    alone, _, _, alone_terms = evaluate_split(params, "friction", "farneback", "buffer_flow", "val", progress=False,
                                              estimators=("ours",))
    assert set(alone) == set(alone_terms) == {"ours"}
    for a, b in zip(alone_terms["ours"], both_terms["ours"], strict=True):
        assert {k: v for k, v in a.items() if k not in COMMON.values()} == {k: v for k, v in b.items()
                                                                          if k not in COMMON.values()}
        assert all(a[k] == a[own] for own, k in COMMON.items())
    assert json.dumps(alone["ours"].metrics(mm), sort_keys=True) == json.dumps(both["ours"].metrics(mm), sort_keys=True)


def test_the_choices_experiment_measures_on_val(repo):
    """experiments/choices.py runs on the pipeline's outputs and writes what the report's protocol section reads."""
    path = repo / "experiments" / "choices.json"
    committed = path.read_bytes()
    try:
        result = subprocess.run(["python", "-m", "experiments.choices"], cwd=repo, env=stage_env(),
                                capture_output=True, text=True)
        assert result.returncode == 0, result.stderr[-3000:]
        out = json.loads(path.read_text())
        settings = SMOKE["grid"]["settings"]
        assert out["split"] == "val" and set(out["farneback_scale"]["1.0"]) == set(settings)
        assert set(out["cnn"]) == set(settings) and set(out["learning_curve"]) == {"friction"}
        assert all(0 <= r["val_accuracy"] <= 1 for runs in out["cnn"].values() for r in runs.values())
        assert set(out["calibrate"]["settings"]) == set(settings)
        assert all(set(r) == {"false", "true"} for r in out["calibrate"]["settings"].values())
        spynet = out["spynet"]["settings"]
        assert set(spynet) == {"as configured", "iterations x0.25", "iterations x0.5", "iterations x2",
                               "scale x2, iterations x0.25",
                               "iterations 6 x3, 4 x3, schedule constant (the default until 2026-12, x0.0035 as "
                               "this profile's iterations)",
                               "schedule constant"}
        assert all(r["ms_per_pair"] > 0 and set(r["learned_levels"]) <= set(range(6)) for r in spynet.values())
        assert spynet["as configured"]["train_s"] is None and all(r["train_s"] > 0 for n, r in spynet.items()
                                                                   if n != "as configured")
        # the configured SpyNet beside the same weights with every level run, where it skips some
        levels = out["spynet_levels"]["settings"]
        first = next(iter(levels))
        assert first.startswith("from level ") and set(levels) <= {first, "with every level"}
        assert all(set(r["epe"]) == set(settings) and r["ms_per_pair"] > 0 for r in levels.values())
        assert levels[first]["epe"] == spynet["as configured"]["epe"]
        # smoke's SpyNet runs at 0.5: the true flow through the resize at twice that, 1.0, is the true flow
        floor = out["spynet_floor"]["settings"]
        assert set(floor) == {"zero flow", "scale 0.5", "scale 1"}
        for s in settings:
            assert floor["zero flow"][s]["mask"] > floor["scale 0.5"][s]["mask"] > floor["scale 1"][s]["mask"] == 0
        # ACCEL_SD's sweep scores ours as evaluate does: at the configured value, the ablation's own accuracy
        from pipeline.evidence import ACCEL_SD
        for s in settings:
            accel = out["accel_sd"]["settings"][s]
            assert {"0.05", "0.1", "0.15", str(ACCEL_SD)} <= set(accel)
            assert all(0 <= r["label_accuracy"] <= 1 and r["position_20"] >= 0 for r in accel.values())
            assert accel[str(ACCEL_SD)]["label_accuracy"] == out["ablation"]["settings"][s]["ours"]["label_accuracy"]
        # every sweep and the ablation pair each other value with the configured one on the same val simulations
        from pipeline.deanimate import PARTS
        sweeps = ("sliding_band", "accel_sd", "bounce_frames", "bounce_iterations", "spin_braking", "through",
                  "replay_start", "launch_share", "wall_spin", "wall_iterations", "wall_or_collision", "early_bounce",
                  "launch_velocity", "bounce_spin", "replay_fit", "replay_height", "step1_together")
        for entry in sweeps:
            values = set(next(iter(out[entry]["settings"].values())))
            assert set(out[entry]["paired"]) < values and len(out[entry]["paired"]) == len(values) - 1, entry
        assert set(out["ablation"]["paired"]) == {*PARTS, "thesis"}
        for diffs in [d for entry in (*sweeps, "ablation") for d in out[entry]["paired"].values()]:
            stats = {k: v for k, v in diffs.items() if k != "spheres"}
            assert set(stats) == {"label_accuracy", "position.1", "position.20"}
            assert all(d["ci"][0] <= d["ci"][1] and d["verdict"] in ("better", "worse", "no difference measured")
                       for d in stats.values())
        # the ablation pairs each switched part with ours as configured over the true spheres both matched: all
        # that ours matches where the part leaves the circles as they are
        ablated = out["ablation"]["paired"]
        matched = sum(json.loads((repo / "metrics" / s / "farneback" / "buffer_flow" / "val" / "ours.json")
                                 .read_text())["matched_spheres"] for s in settings)
        assert all(ablated[part]["spheres"] == matched for part in ("velocity", "labels", "spin", "launch", "decision"))
        # the thesis's row is over the spheres both estimators matched in the configured run: its val compare.json's
        common = sum(json.loads((repo / "metrics" / s / "farneback" / "buffer_flow" / "val" / "compare.json")
                                .read_text())["position.20"]["common"]["spheres"] for s in settings)
        assert ablated["thesis"]["spheres"] == common
        # so do the other module constants' sweeps at their configured values
        from pipeline.deanimate import (BOUNCE_SPIN, EARLY_BOUNCE, LAUNCH_VELOCITY, REPLAY_FIT, REPLAY_HEIGHT,
                                        REPLAY_START, SPIN_BRAKING, THROUGH, WALL_ITERATIONS, WALL_OR_COLLISION,
                                        WALL_SPIN)
        from pipeline.evidence import LAUNCH_SHARE
        for s in settings:
            ours = out["ablation"]["settings"][s]["ours"]["position_20"]
            for entry, value in (("spin_braking", SPIN_BRAKING), ("through", THROUGH), ("replay_start", REPLAY_START),
                                 ("launch_share", LAUNCH_SHARE), ("wall_spin", WALL_SPIN),
                                 ("wall_iterations", WALL_ITERATIONS), ("wall_or_collision", WALL_OR_COLLISION),
                                 ("early_bounce", EARLY_BOUNCE), ("launch_velocity", LAUNCH_VELOCITY),
                                 ("bounce_spin", BOUNCE_SPIN), ("replay_fit", REPLAY_FIT),
                                 ("replay_height", REPLAY_HEIGHT), ("step1_together", "configured")):
                assert np.isclose(out[entry]["settings"][s][str(value)]["position_20"], ours, rtol=1e-9), entry
            assert 0 <= out["evidence"][s]["launch_share"] <= 1
        for r in (out["detector_inputs"][s]["farneback"] for s in settings):
            assert r["spheres"] > 0 and 0 <= r["ours"] <= 1 and 0 <= r["thesis"] <= 1
        # its rows of ours as configured and of the thesis's estimator are the evaluate stages' val numbers, bit for
        # bit (the report's ablation section says whether they still are)
        from pipeline.report import ablation_row
        for s in settings:
            for e in ("ours", "thesis"):
                m = json.loads((repo / "metrics" / s / "farneback" / "buffer_flow" / "val" / f"{e}.json").read_text())
                assert ablation_row(m) == {k: out["ablation"]["settings"][s][e][k] for k in ablation_row(m)}, (s, e)
        # the configured SpyNet is the train_spynet stage's: its val EPE is the flow stage's
        epe = json.loads((repo / "metrics" / "flow" / "mass" / "spynet.json").read_text())["flow_epe"]["val"]["mask"]
        assert np.isclose(spynet["as configured"]["epe"]["mass"]["mask"], epe)
    finally:
        path.write_bytes(committed)
