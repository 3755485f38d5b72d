"""Where the stages read and write, relative to the project root: the contract of ../shared/DESIGN.md.

The one module that spells out data/, models/, metrics/, dvclive/ and reports/ (dvc.yaml names the same
paths for DVC); pipeline/ takes the paths it is given.
"""

from __future__ import annotations

from pathlib import Path

SIMS = Path("data/sims")
SPYNET = Path("models/spynet/model.pt")
METRICS = Path("metrics")
REPORTS = Path("reports")
PUBLISHED = Path("reference/thesis_results.json")  # the thesis's own numbers, copied as data
CHOICES = Path("experiments/choices.json")  # the val numbers behind the tuned constants (experiments/choices.py)
BUFFER_Q = Path("experiments/buffer_q.json")  # each buffer size's results, as DVC experiments (experiments/buffer_q.py)


def sims(setting: str, split: str | None = None) -> Path:
    """data/sims/<setting>[/<split>]: sim-NNNNN/ folders (pipeline.dataset)."""
    return SIMS / setting / split if split else SIMS / setting


def flows(setting: str, method: str, split: str | None = None) -> Path:
    """data/flow/<setting>/<method>[/<split>]: sim-NNNNN.npz (pipeline.flow)."""
    root = Path("data/flow") / setting / method
    return root / split if split else root


def proposals(setting: str, flow: str, split: str | None = None) -> Path:
    """data/proposals/<setting>/<flow>[/<split>.parquet]."""
    root = Path("data/proposals") / setting / flow
    return root / f"{split}.parquet" if split else root


def model(setting: str, flow: str, input_name: str) -> Path:
    """models/<setting>/<flow>/<input>/model.pt: the CNN (pipeline.cnn)."""
    return Path("models") / setting / flow / input_name / "model.pt"


def dvclive(setting: str, flow: str, input_name: str) -> Path:
    return Path("dvclive") / setting / flow / input_name


def flow_metrics(setting: str, flow: str, root: Path = METRICS) -> Path:
    return root / "flow" / setting / f"{flow}.json"


def proposal_metrics(setting: str, flow: str, root: Path = METRICS) -> Path:
    return root / "proposals" / setting / f"{flow}.json"


def evaluation(setting: str, flow: str, input_name: str, name: str, suffix: str = ".json", root: Path = METRICS,
               split: str = "test") -> Path:
    """metrics/<setting>/<flow>/<input>/<name>.json (name: an estimator, compare or headline), <estimator>_steps.csv
    (suffix `_steps.csv`): the test split's; the val split's in the folder's val/."""
    cell = root / setting / flow / input_name
    return (cell if split == "test" else cell / split) / f"{name}{suffix}"
