"""The report's sections of experiments measured at a commit (the buffer size, the ablation) say whether they were
measured against this run; the buffer size's, which targets each q meets."""

import copy
import json
import subprocess

import yaml

from experiments.buffer_q import KEYS, SETTINGS, stages
from pipeline.report import ablation_row, buffer_q_section, choices_section, not_this_run, parts_section
from stages import paths
from stages.report import Results
from tests.conftest import BIN, ROOT


class Measured(Results):
    """This run's metrics under root, beside the buffer-size experiments `bq` (experiments/buffer_q.json's shape)
    and the choices' experiments `choices` (experiments/choices.json's)."""

    def __init__(self, root, bq: dict | None = None, choices: dict | None = None):
        super().__init__(root)
        self._bq, self._choices = bq, choices

    def buffer_q(self) -> dict | None:
        return self._bq

    def choices(self) -> dict | None:
        return self._choices


def cells(value: dict) -> dict:
    """{setting: {flow: {split: {key: {estimator: {value, ci}}}}}} with value[key] for ours, and the thesis's 1 more."""
    row = lambda v: {"value": v, "ci": [v - 0.01, v + 0.01]}  # noqa: E731
    return {s: {f: {split: {k: {"ours": row(value[k]), "thesis": row(value[k] + 1)} for k in KEYS}
                    for split in ("val", "test")} for f in ("farneback", "spynet")} for s in SETTINGS}


def written(root, numbers: dict) -> None:
    """compare.json files under root that hold `numbers` (the shape of `cells`)."""
    for setting, flows in numbers.items():
        for flow, splits in flows.items():
            for split, keys in splits.items():
                path = paths.evaluation(setting, flow, "buffer_flow", "compare", root=root, split=split)
                path.parent.mkdir(parents=True, exist_ok=True)
                path.write_text(json.dumps(keys))


def test_the_buffer_size_table_says_whether_its_baseline_is_this_run(tmp_path, smoke_params):
    base = str(smoke_params["buffer"]["q"])
    bq = {"commit": "abc1234", "settings": list(SETTINGS),
          "q": {base: cells({"label_accuracy": 0.85, "position.1": 0.30, "position.20": 12.0, "velocity.1": 0.20}),
                "8": cells({"label_accuracy": 0.95, "position.1": 0.20, "position.20": 8.0, "velocity.1": 0.30})}}
    written(tmp_path, bq["q"][base])
    res = Measured(tmp_path, bq)
    assert not_this_run(bq["q"][base], res) == []
    text = buffer_q_section(smoke_params, res, {})[2]
    assert f"q = {base} is this run," in text and "not this run's" not in text
    assert (f"label target (>= 0.90) in 0 of 4 at q = {base}, 4 of 4 at q = 8; position at step 1 <= 0.25 px in "
            f"0 of 4 at q = {base}, 4 of 4 at q = 8; velocity at step 1 <= 0.25 px/frame in 4 of 4 at q = {base}, "
            "0 of 4 at q = 8.") in text
    assert "lowest at q = 8" in text

    changed = copy.deepcopy(bq["q"][base])
    changed["friction"]["farneback"]["test"]["position.20"]["ours"]["value"] += 1.0
    written(tmp_path, changed)
    stale = not_this_run(bq["q"][base], res)
    assert stale == ["friction/farneback test position.20 ours: 12.000 there, 13.000 here"]
    text = buffer_q_section(smoke_params, res, {})[2]
    assert f"q = {base} is this run," not in text and f"(1 of 64 numbers differ, e.g. {stale[0]})" in text

    other = {**smoke_params, "buffer": {**smoke_params["buffer"], "q": 4}}  # a q that was never measured
    assert "none is this run's q = 4," in buffer_q_section(other, res, {})[2]


def test_the_buffer_size_experiments_run_the_evaluate_stages_whose_numbers_they_read():
    flows = yaml.safe_load((ROOT / "params.yaml").read_text())["grid"]["flows"]  # the grid dvc.yaml's matrix reads
    listed = subprocess.run([str(BIN / "dvc"), "stage", "list", "--name-only"], cwd=ROOT, capture_output=True,
                            text=True, check=True).stdout.split()
    names = stages(flows)
    assert names == [f"evaluate@{s}-{f}-buffer_flow" for s in ("friction", "mass_friction") for f in flows]
    assert set(names) <= set(listed)


def test_the_ablation_says_whether_its_configured_rows_are_this_runs_val(tmp_path, smoke_params):
    def metrics(v: float) -> dict:  # an evaluate stage's ours.json or thesis.json, as far as the ablation reads it
        return {"label_accuracy": 0.9, "detection": {"miou": 0.99}, "position_error": {"1": {"mean": v / 20},
                "20": {"mean": v}}, "velocity_error": {"1": {"mean": v / 30}}, "recon_mse": 3e-4}

    for s in SETTINGS:
        for e, v in (("ours", 5.0), ("thesis", 20.0)):
            path = paths.evaluation(s, "farneback", "buffer_flow", e, root=tmp_path, split="val")
            path.parent.mkdir(parents=True, exist_ok=True)
            path.write_text(json.dumps(metrics(v)))
    ab = {"commit": "abc1234", "parts": ["detector"], "paired": {},
          "settings": {s: {"ours": ablation_row(metrics(5.0)), "thesis": ablation_row(metrics(20.0)),
                           "detector": {**ablation_row(metrics(9.0)), "value": "thesis"}} for s in SETTINGS}}
    text = parts_section(smoke_params, Measured(tmp_path, choices={"ablation": ab}), {})[2]
    assert "Its rows of ours as configured and of the thesis's estimator are this run's val numbers." in text

    ab["settings"]["friction"]["thesis"]["position_20"] = 21.0
    text = parts_section(smoke_params, Measured(tmp_path, choices={"ablation": ab}), {})[2]
    assert "are not this run's val numbers** (friction/thesis)" in text

    # the part whose loss costs most is the one whose paired difference (over the spheres both matched) is largest,
    # not the one whose own mean is: `detector: thesis`'s own spheres are fewer and harder
    def diff(v: float) -> dict:
        return {"value": v, "ci": [v - 1, v + 1], "verdict": "worse"}

    ab["parts"] = ["detector", "labels"]
    for s in SETTINGS:
        ab["settings"][s]["labels"] = {**ablation_row(metrics(8.0)), "value": "cnn"}
    ab["paired"] = {name: {"label_accuracy": diff(0.0), "position.1": diff(0.1), "position.20": diff(v)}
                    for name, v in (("thesis", 15.0), ("detector", 2.0), ("labels", 3.0))}
    ab["paired"]["detector"]["spheres"] = 570
    lines = "\n".join(parts_section(smoke_params, Measured(tmp_path, choices={"ablation": ab}), {})).splitlines()
    assert "the part whose loss costs most there is `labels` (3.00 [2.00, 4.00] px more without it" in lines[2]
    assert any(line.startswith("| ours, `detector: thesis` |") and line.endswith("| 570 |") for line in lines)


def test_the_spynet_rows_get_this_runs_epe_beside_them_only_where_it_is_not_theirs(tmp_path, smoke_params):
    settings = smoke_params["grid"]["settings"]
    epe = {s: 0.5 + i / 10 for i, s in enumerate(settings)}
    for s in settings:
        path = paths.flow_metrics(s, "spynet", root=tmp_path)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps({"flow_epe": {"val": {"mask": epe[s]}}}))
    spynet = {"commit": "abc1234", "settings": {"as configured": {
        "train_s": None, "ms_per_pair": 20.0, "epe": {s: {"mask": epe[s]} for s in settings}}}}

    def rows() -> list[str]:
        res = Measured(tmp_path, choices={"commit": "abc1234", "spynet": spynet})
        text = "\n".join(choices_section(smoke_params, res, {}))
        return [line for line in text.splitlines() if line.startswith("| SpyNet as configured")]

    assert len(rows()) == 1
    spynet["settings"]["as configured"]["epe"][settings[0]]["mask"] += 0.01  # measured on another model
    assert len(rows()) == 2 and "this run's" in rows()[1] and rows()[1].endswith(
        " | " + " / ".join(f"{epe[s]:.3f}" for s in settings) + " |")
