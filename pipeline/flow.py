"""Dense optical flow for the buffer windows: Farnebäck (OpenCV), SpyNet (PyTorch), ground truth.

Flow convention (OpenCV's): flow[y, x] = (u, v) such that image1[y, x] ~ image2[y + v, x + u].
For each pair of consecutive frames (a, a+1) a window needs, the stage stores the
forward flow a -> a+1 (the CNN's input) and the backward flow a+1 -> a (backtracking
and velocity, thesis eq. 3.11-3.15) in the splits `flow.backward_splits` names, on
grayscale frames, as float16:

    data/flow/<setting>/<method>/<split>/sim-NNNNN.npz
        starts    (W,)          window starts t (buffer frames t+1 .. t+q)
        pairs     (P,)          first frame a of each stored pair
        forward   (P, H, W, 2)  flow a -> a+1
        backward  (P, H, W, 2)  flow a+1 -> a; (0, H, W, 2) in a split without backward flows

Only the thesis's estimator reads backward flows (ours follows its detections) and it
is scored on the test split, so by default the train and val splits store none: half
the flow stage's work.
"""

from __future__ import annotations

import os
import zipfile
import zlib
from pathlib import Path

import cv2
import numpy as np

from pipeline.errors import DataError
from pipeline.windows import buffer_pairs, window_starts

FLOW_METHODS = ("farneback", "spynet")


def gray(frames: np.ndarray) -> np.ndarray:
    """RGB uint8 (..., H, W, 3) -> grayscale uint8 (..., H, W): the thesis's G(i)."""
    flat = frames.reshape(-1, *frames.shape[-3:])
    return np.stack([cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in flat]).reshape(frames.shape[:-1])


def downscale(gray: np.ndarray, scale: float) -> np.ndarray:
    """Grayscale frames (N, H, W) resized by `scale` (area averaging); as they are at scale 1."""
    if scale == 1.0:
        return gray
    h, w = gray.shape[-2:]
    size = (max(int(round(w * scale)), 8), max(int(round(h * scale)), 8))
    return np.stack([cv2.resize(g, size, interpolation=cv2.INTER_AREA) for g in gray])


def upscale_flows(flows: np.ndarray, h: int, w: int) -> np.ndarray:
    """Flows (N, h', w', 2) of downscaled frames -> (N, H, W, 2) in full-size pixels."""
    if flows.shape[1:3] == (h, w):
        return flows
    sx, sy = w / flows.shape[2], h / flows.shape[1]
    flows = np.stack([cv2.resize(f, (w, h), interpolation=cv2.INTER_LINEAR) for f in flows])
    flows[..., 0] *= sx
    flows[..., 1] *= sy
    return flows


def farneback(gray1: np.ndarray, gray2: np.ndarray, params: dict) -> np.ndarray:
    """cv2.calcOpticalFlowFarneback(prev=gray1, next=gray2) with the configured parameters, on the
    frames resized by params["scale"] (flow returned at full size).

    At 0.5 a sphere's displacement of up to ~20 px a frame halves, within reach of the
    pyramid: on the default profile's test split the EPE on the spheres falls from
    0.75-1.52 px to 0.20-0.23 px at ~40% of the time, while the flow spreads onto the
    still background (EPE over the frame 0.31-0.49 -> 0.66-0.98 px).
    """
    h, w = gray1.shape
    scale = float(params["scale"])
    a, b = downscale(gray1[None], scale)[0], downscale(gray2[None], scale)[0]
    flow = cv2.calcOpticalFlowFarneback(
        a, b, None, float(params["pyr_scale"]), int(params["levels"]), int(params["winsize"]),
        int(params["iterations"]), int(params["poly_n"]), float(params["poly_sigma"]), int(params["flags"]),
    )
    return upscale_flows(flow[None], h, w)[0]


def ground_truth_flow(mask_src: np.ndarray, centres_src: np.ndarray, centres_dst: np.ndarray) -> np.ndarray:
    """A sphere's pixels move with its projected centre; the background does not move.

    mask_src (H, W) holds i + 1 for ball i in the source frame; centres (n, 2) in pixels.
    """
    lut = np.zeros((len(centres_src) + 1, 2), dtype=np.float32)
    lut[1:] = centres_dst - centres_src
    return lut[mask_src]


def spynet_flows(model, gray_a: np.ndarray, gray_b: np.ndarray, scale: float, batch_size: int = 8) -> np.ndarray:
    """SpyNet on grayscale frames (replicated to 3 channels), optionally at a reduced scale.

    At scale s < 1 the frames are resized by s, and the flow resized back and divided by s.
    """
    from pipeline.spynet import flow_pairs

    h, w = gray_a.shape[-2:]
    gray_a, gray_b = downscale(gray_a, scale), downscale(gray_b, scale)
    rgb_a = np.repeat(gray_a[..., None], 3, axis=-1)
    rgb_b = np.repeat(gray_b[..., None], 3, axis=-1)
    flows = upscale_flows(flow_pairs(model, rgb_a, rgb_b, batch_size=batch_size), h, w)
    return flows.astype(np.float32)


def save_flow(path: Path, starts: np.ndarray, pairs: np.ndarray, forward: np.ndarray, backward: np.ndarray) -> None:
    """Compressed npz (flows are zero on the background), written to a temporary name then renamed."""
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    np.savez_compressed(tmp, starts=starts.astype(np.int64), pairs=pairs.astype(np.int64),
                        forward=forward.astype(np.float16), backward=backward.astype(np.float16))
    os.replace(tmp, path)


FLOW_KEYS = ("starts", "pairs", "forward", "backward")


def load_flow(path: Path | str) -> dict:
    """Read and validate one npz; a missing or corrupt file raises DataError naming it."""
    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: missing")
    try:
        with np.load(path) as data:
            missing = [k for k in FLOW_KEYS if k not in data.files]
            if missing:
                raise DataError(f"{path}: missing arrays {', '.join(missing)}")
            out = {k: data[k] for k in FLOW_KEYS}
    except (zipfile.BadZipFile, ValueError, OSError, EOFError) as exc:
        raise DataError(f"{path}: corrupt npz ({exc})") from None
    P = len(out["pairs"])
    fwd, bwd = out["forward"], out["backward"]
    if fwd.shape[0] != P or fwd.shape[-1:] != (2,) or (bwd.shape != fwd.shape and bwd.shape != (0, *fwd.shape[1:])):
        raise DataError(f"{path}: flow arrays do not match {P} pairs")
    return out


class FlowFile:
    """Look up the stored flows of one simulation by frame pair."""

    def __init__(self, path: Path | str):
        self.path = Path(path)
        data = load_flow(self.path)
        self.starts = data["starts"]
        self._index = {int(a): k for k, a in enumerate(data["pairs"])}
        self._forward, self._backward = data["forward"], data["backward"]

    def _row(self, a: int) -> int:
        if a not in self._index:
            raise DataError(f"{self.path}: no flow stored for frames {a} -> {a + 1}")
        return self._index[a]

    def forward(self, a: int) -> np.ndarray:
        """Flow a -> a+1 as float32 (H, W, 2)."""
        return self._forward[self._row(a)].astype(np.float32)

    @property
    def has_backward(self) -> bool:
        return len(self._backward) > 0

    def backward(self, a: int) -> np.ndarray:
        """Flow a+1 -> a as float32 (H, W, 2)."""
        if not self.has_backward:
            raise DataError(f"{self.path}: holds no backward flows (flow.backward_splits)")
        return self._backward[self._row(a)].astype(np.float32)


# --- one simulation, one split -------------------------------------------------

def sim_flows(sim_dir: Path, setting: str, split: str, params: dict, method: str, model=None):
    """The flows one simulation's windows need, and (for scoring) the ground truth.

    Returns (starts, pairs, forward, backward, epe) where epe holds the summed
    end-point errors and pixel counts inside masks and over the frame (test split only;
    zeros elsewhere). backward is empty in a split outside flow.backward_splits.
    """
    from pipeline.dataset import load_info, load_simulation

    buf, fp = params["buffer"], params["flow"]
    info = load_info(sim_dir)
    starts = window_starts(params["seed"], setting, split, int(info["index"]), int(fp["windows"][split]),
                           int(info["num_frames"]), int(buf["q"]), int(buf["future"]))
    pairs = buffer_pairs(starts, int(buf["q"]))
    ids = sorted(set(pairs.tolist()) | set((pairs + 1).tolist()))
    scored = split == "test"
    sim = load_simulation(sim_dir, frame_ids=ids, with_masks=scored)
    at = {j: k for k, j in enumerate(ids)}
    g = gray(sim.frames)
    a, b = g[[at[int(x)] for x in pairs]], g[[at[int(x) + 1] for x in pairs]]
    with_backward = split in fp["backward_splits"]
    if method == "farneback":
        forward = np.stack([farneback(x, y, fp["farneback"]) for x, y in zip(a, b)])
        backward = np.stack([farneback(y, x, fp["farneback"]) for x, y in zip(a, b)]) if with_backward else None
    elif method == "spynet":
        scale = float(fp["spynet"]["scale"])
        forward = spynet_flows(model, a, b, scale)
        backward = spynet_flows(model, b, a, scale) if with_backward else None
    else:
        raise DataError(f"flow: unknown method {method!r}")
    if backward is None:
        backward = np.zeros((0, *forward.shape[1:]), forward.dtype)
    centres = sim.positions_px()  # (n, T, 2)
    epe = np.zeros(4)  # mask sum, mask count, frame sum, frame count
    for k, x in enumerate(pairs if scored else []):
        x = int(x)
        directions = [(forward[k], x, x + 1)] + ([(backward[k], x + 1, x)] if len(backward) else [])
        for flow, src, dst in directions:
            mask = sim.masks[at[src]]
            gt = ground_truth_flow(mask, centres[:, src], centres[:, dst])
            err = np.linalg.norm(flow.astype(np.float32) - gt, axis=-1)
            inside = mask > 0
            epe += [err[inside].sum(), inside.sum(), err.sum(), err.size]
    return starts, pairs, forward, backward, epe


def load_spynet(path: Path | str):
    """The SpyNet the flow stage uses: models/spynet/model.pt written by train_spynet."""
    import torch

    from pipeline.spynet import SpyNet

    path = Path(path)
    if not path.is_file():
        raise DataError(f"{path}: SpyNet model is missing (run the train_spynet stage)")
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
        model = SpyNet(levels=int(ckpt["levels"]))
        model.load_state_dict(ckpt["state_dict"])
    except Exception as exc:  # unpickling, key and shape errors all mean a bad checkpoint
        raise DataError(f"{path}: not a SpyNet checkpoint ({type(exc).__name__}: {exc})".splitlines()[0]) from None
    return model.eval()


def _sim_flow_file(sim_dir: Path, path: Path, setting: str, split: str, params: dict, method: str, model):
    """sim_flows of one simulation saved to `path`: (file size, pairs computed, EPE sums, seconds)."""
    import time

    if method == "spynet":
        import torch

        torch.set_num_threads(1)
    start = time.perf_counter()
    starts, pairs, forward, backward, epe = sim_flows(sim_dir, setting, split, params, method, model)
    seconds = time.perf_counter() - start
    save_flow(path, starts, pairs, forward, backward)
    return path.stat().st_size, len(pairs) + len(backward), epe, seconds


def flow_setting(params: dict, setting: str, method: str, sims_root: Path, out: Path, model=None,
                 progress: bool = True) -> dict:
    """All splits of one setting with one method into `out` (via `out`.tmp); returns the test metrics."""
    import shutil

    from joblib import Parallel, delayed
    from tqdm import tqdm

    from pipeline.dataset import sim_dirs
    from pipeline.scene import SPLITS

    tmp = out.with_name(out.name + ".tmp")
    if tmp.exists():
        shutil.rmtree(tmp)
    n_jobs = int(params["parallel"]["n_jobs"])
    totals, sizes, pairs_done, seconds = np.zeros(4), [], 0, 0.0
    for split in SPLITS:
        dirs = sim_dirs(Path(sims_root) / split)
        if not dirs:
            raise DataError(f"{Path(sims_root) / split}: no simulations in split {split}")
        # One simulation per worker, saved there: the workers compress in parallel and send back
        # numbers, not flows. SpyNet runs on one torch thread a worker: on these small frames a
        # second thread gains it nothing, a second worker ~1.6x (and the flows are the same bits).
        jobs = (delayed(_sim_flow_file)(d, tmp / split / f"{d.name}.npz", setting, split, params, method, model)
                for d in dirs)
        results = Parallel(n_jobs=n_jobs, return_as="generator")(jobs)
        for size, pairs, epe, dt in tqdm(results, total=len(dirs), desc=f"flow {setting}/{method}/{split}",
                                         unit="sim", disable=not progress):
            sizes.append(size)
            pairs_done += pairs
            seconds += dt
            if split == "test":
                totals += epe
    if out.exists():
        shutil.rmtree(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    os.replace(tmp, out)
    return {
        "flow_epe": {"mask": float(totals[0] / max(totals[1], 1)), "frame": float(totals[2] / max(totals[3], 1))},
        "npz_kb_per_sim": float(np.mean(sizes) / 1e3),
        "ms_per_pair": float(1e3 * seconds / max(pairs_done, 1)),
    }


def _spynet_pairs(sim_dir: Path, firsts: np.ndarray, scale: float, moving_weight: float) -> list[tuple]:
    """(frame, next frame, true flow, loss weights) at the SpyNet scale for each first frame, both directions."""
    from pipeline.dataset import load_simulation

    ids = sorted(set(firsts.tolist()) | set((firsts + 1).tolist()))
    at = {j: k for k, j in enumerate(ids)}
    sim = load_simulation(sim_dir, frame_ids=ids)
    centres = sim.positions_px()
    g = gray(sim.frames)
    out = []
    for a in firsts:
        for src, dst in ((a, a + 1), (a + 1, a)):
            gt = ground_truth_flow(sim.masks[at[src]], centres[:, src], centres[:, dst])
            x, y, f, m = g[at[src]], g[at[dst]], gt, (sim.masks[at[src]] > 0).astype(np.float32)
            if scale != 1.0:  # the frames as spynet_flows resizes them, the truth to match
                x, y = downscale(np.stack([x, y]), scale)
                size = x.shape[::-1]
                f = cv2.resize(f, size, interpolation=cv2.INTER_AREA) * np.float32(scale)
                m = cv2.resize(m, size, interpolation=cv2.INTER_AREA)
            out.append((x, y, f, 1.0 + (moving_weight - 1.0) * m))
    return out


def spynet_training_set(params: dict, sims_root: Path, progress: bool = True):
    """Consecutive-frame pairs from the train splits of grid.settings, both directions, with ground truth.

    Returns grayscale-as-RGB images at the SpyNet scale (N, h, w, 3) twice, flows (N, h, w, 2)
    and per-pixel loss weights (N, h, w) that count sphere pixels `moving_weight` times.
    Whole frames: train_spynet crops the fine levels itself (flow.spynet.train.crop).
    The pairs are drawn here, in order, and read in parallel: the same set for any n_jobs.
    """
    from joblib import Parallel, delayed
    from tqdm import tqdm

    from pipeline.dataset import load_info, sim_dirs

    sp = params["flow"]["spynet"]
    tr = sp["train"]
    rng = np.random.default_rng(np.random.SeedSequence([int(params["seed"]), zlib.crc32(b"spynet")]))
    dirs = [d for s in params["grid"]["settings"] for d in sim_dirs(Path(sims_root) / s / "train")]
    dirs = dirs[: int(tr["max_sims"])] if tr.get("max_sims") else dirs
    if not dirs:
        raise DataError(f"{sims_root}: no train simulations of grid.settings to train SpyNet on")
    jobs = []
    for sim_dir in dirs:
        T = int(load_info(sim_dir)["num_frames"])
        firsts = rng.choice(T - 1, size=min(int(tr["pairs_per_sim"]), T - 1), replace=False)
        jobs.append(delayed(_spynet_pairs)(sim_dir, firsts, float(sp["scale"]), float(tr["moving_weight"])))
    runner = Parallel(n_jobs=int(params["parallel"]["n_jobs"]), return_as="generator")
    samples = [pair for sim in tqdm(runner(jobs), total=len(jobs), desc="spynet pairs", unit="sim",
                                    disable=not progress) for pair in sim]
    ones, twos, flows, weights = zip(*samples)
    rgb = lambda xs: np.repeat(np.stack(xs)[..., None], 3, axis=-1)  # noqa: E731
    return rgb(ones), rgb(twos), np.stack(flows).astype(np.float32), np.stack(weights).astype(np.float32)
