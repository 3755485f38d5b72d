"""`vda`: the trained models on anyone's footage. `vda predict INPUT --setting S --output DIR`.

INPUT is a folder of frames (PNG/JPG, natural order) or a video OpenCV reads. Frames start..start+q-1
are the buffer; the state at the last of them is de-animated and rolled forward `--future` frames.
Exit status: 0 done, 2 bad input (one line naming the file or option), 1 an internal error. The
output folder is written whole or not at all.
"""

from __future__ import annotations

import argparse
import csv
import io
import json
import sys
import time
from pathlib import Path

BAD_INPUT, INTERNAL = 2, 1
FLOW = "farneback"  # the flow of the models vda reads (SpyNet's also needs models/spynet)


def parser() -> argparse.ArgumentParser:
    top = argparse.ArgumentParser(prog="vda", description="Visual de-animation of spheres rolling in a box.")
    verbs = top.add_subparsers(dest="verb", metavar="{predict}")
    p = verbs.add_parser("predict", help="de-animate a clip and predict its future",
                         description="De-animate q frames of a clip (a folder of frames or a video) and predict "
                                     "the next frames with PyBullet.")
    p.add_argument("input", type=Path, help="a folder of PNG/JPG frames or a video file (MP4, AVI, ...)")
    p.add_argument("--setting", required=True, help="which intrinsics vary: mass, friction, material, mass_friction")
    p.add_argument("--output", required=True, type=Path, help="output folder (replaced whole)")
    p.add_argument("--camera", type=Path, help="camera JSON: K, R, t [, dist] or view_matrix, projection_matrix; "
                                               "with width, height (default: the generator's camera)")
    p.add_argument("--model", type=Path, help="CNN checkpoint (default: models/<setting>/farneback/<input>/model.pt)")
    p.add_argument("--input-kind", default="buffer_flow", help="the model's input (default buffer_flow)")
    p.add_argument("--params", type=Path, default=Path("params.yaml"), help="the project's params (world, flow)")
    p.add_argument("--q", type=int, help="buffer frames (default: params buffer.q)")
    p.add_argument("--start", type=int, default=0, help="first buffer frame")
    p.add_argument("--future", type=int, default=20, help="frames to predict after the buffer")
    p.add_argument("--fps", type=float, help="the clip's frame rate (default: the video's, else params generate.fps)")
    p.add_argument("--launch", type=int, help="the frame in which the spheres were launched without spin (0 for the "
                                            "generator's clips): ours then puts the spin of sliding since; default: "
                                            "unknown, the spin of rolling")
    p.add_argument("--background", type=Path, help="an image of the empty scene (default: the clip's temporal median)")
    p.add_argument("--all-windows", action="store_true", help="every window of the clip: one row per window and sphere")
    p.add_argument("--no-render", action="store_true", help="write no predicted frames or animation")
    return top


def main(argv: list[str] | None = None) -> int:
    args = parser().parse_args(argv)
    if args.verb is None:
        parser().print_help()
        return BAD_INPUT
    from pipeline.errors import PipelineError

    try:
        predict(args)
    except PipelineError as e:
        print(f"error: {e}", file=sys.stderr)
        return BAD_INPUT
    except Exception as e:  # noqa: BLE001 - the one line, then a non-zero exit
        print(f"internal error: {type(e).__name__}: {e}", file=sys.stderr)
        return INTERNAL
    return 0


def note(text: str) -> None:
    print(f"note: {text}", file=sys.stderr)


def check_options(args, num_frames: int, q: int) -> None:
    from pipeline.errors import ConfigError

    if q < 2:
        raise ConfigError(f"--q: needs at least 2 buffer frames, got {q}")
    if args.future < 1:
        raise ConfigError(f"--future: needs at least 1 frame, got {args.future}")
    if args.fps is not None and args.fps <= 0:
        raise ConfigError(f"--fps: must be positive, got {args.fps}")
    if not 0 <= args.start <= num_frames - q:
        raise ConfigError(f"--start: {args.start} leaves no {q} buffer frames in a clip of {num_frames}")
    if args.launch is not None and not 0 <= args.launch < num_frames:
        raise ConfigError(f"--launch: {args.launch} is not a frame of a clip of {num_frames}")


def predict(args) -> None:
    from pipeline.config import load_params
    from pipeline.cpu import pin

    params = load_params(args.params)
    pin(params["cpu"])  # before numpy, OpenCV and torch load: the arithmetic of the stages (pipeline/cpu.py)
    from pipeline.atomic import atomic_dir
    from pipeline.camera import Camera
    from pipeline.footage import (background, crop_for, is_plain_white, launched, load_camera, on_white,
                                  predict_windows, read_frames, read_image, undistort, video_fps)
    from pipeline.errors import ConfigError, DataError
    from pipeline.scene import check_setting
    from stages import paths

    check_setting(args.setting)
    q = int(params["buffer"]["q"] if args.q is None else args.q)
    frames = read_frames(args.input)
    check_options(args, len(frames), q)
    h, w = frames[0].shape[:2]
    camera, dist, said = load_camera(args.camera, w, h, params["camera"], params["world"])
    note(said)
    fps = float(args.fps or video_fps(args.input) or params["generate"]["fps"])
    hz = int(params["world"]["physics_hz"])
    if hz % round(fps):
        raise ConfigError(f"--fps: the physics steps at world.physics_hz={hz}, which {fps:g} fps does not divide; "
                          "resample the clip or give --params with a physics_hz that it divides")
    seen = undistort(frames, camera, dist)
    bg = background(seen, read_image(args.background) if args.background else None)
    frames = seen
    if not is_plain_white(bg):
        note("background: " + (str(args.background) if args.background else "the clip's temporal median"))
        frames = [on_white(f, bg) for f in seen]
    model = args.model or paths.model(args.setting, FLOW, args.input_kind)
    if args.model is None and not model.is_file():
        raise DataError(f"{model}: missing; `make run` here trains it, or pass --model")
    from pipeline.cnn import load_checkpoint  # torch: after the options and files that need none are checked
    from pipeline.deanimate import Deanimator, inference_threads

    cnn, meta = load_checkpoint(model, args.setting, args.input_kind)
    meta = crop_for(meta, camera, Camera.from_params(params["camera"], params["world"]))
    inference_threads(int(params["cpu"]["threads"]))
    dean = Deanimator(cnn, meta, params, camera, int(round(fps)), FLOW, "ours")
    starts = range(0, len(frames) - q + 1) if args.all_windows else [args.start]
    with atomic_dir(args.output) as out:
        if args.all_windows:
            from tqdm import tqdm

            rows = []
            windows = predict_windows(dean, frames, q, args.future, starts, launch=args.launch)
            for s, pred in tqdm(windows, total=len(starts), desc="windows", unit="window", file=sys.stderr):
                rows += state_rows(pred, s, q)
            (out / "windows.csv").write_text(csv_text(rows))
            note(f"{len(starts)} windows, {len(rows)} rows: {out.name.removesuffix('.tmp')}/windows.csv")
        s = args.start
        pred = dean.predict(frames[s:s + q], args.future, first=launched(s, args.launch))
        state = {"input": str(args.input), "start": s, "q": q, "fps": fps, "setting": args.setting,
                 "model": str(model), "camera": camera.to_json(), "timings_ms":
                 {k: 1000 * v for k, v in pred.timings.items()} | {"total": 1000 * pred.elapsed},
                 "spheres": [{k: v for k, v in row.items() if k != "window_start"}
                             for row in state_rows(pred, s, q)]}
        if not state["spheres"]:
            note("no spheres found in the last buffer frame: the state is empty")
        (out / "state.json").write_text(json.dumps(state, indent=2))
        (out / "trajectory.csv").write_text(csv_text(trajectory_rows(pred, camera, s, q, fps)))
        if not args.no_render:
            write_frames(out, dean, pred, seen, bg, s, q, args.future)


def state_rows(pred, start: int, q: int) -> list[dict]:
    """One row per sphere: the state at the last buffer frame."""
    rows = []
    s0 = pred.states[0]
    for k, ball in enumerate(pred.balls):
        x, y, r = pred.circles[-1, k]
        rows.append({
            "window_start": start, "frame": start + q - 1, "sphere": k,
            "image_x": float(x), "image_y": float(y), "image_r": float(r),
            "x": float(s0[k, 0]), "y": float(s0[k, 1]), "z": float(s0[k, 2]), "radius": ball.radius,
            "vx": float(s0[k, 7]), "vy": float(s0[k, 8]),
            "spin_x": float(s0[k, 10]), "spin_y": float(s0[k, 11]), "spin_z": float(s0[k, 12]),
            "colour": [float(c) for c in ball.color], "label": int(pred.labels[k]),
            "probabilities": [float(p) for p in pred.probs[k]],
            "mass": ball.mass, "rolling_friction": ball.rolling_friction,
        })
    return rows


def trajectory_rows(pred, camera, start: int, q: int, fps: float) -> list[dict]:
    """Predicted world and image positions and velocities of every sphere in every future frame."""
    rows = []
    for step, state in enumerate(pred.states):
        img = camera.project(state[:, 0:3])
        vimg = camera.velocity_to_pixels(state[:, 0:3], state[:, 7:10], fps)
        for k in range(state.shape[0]):
            rows.append({"frame": start + q - 1 + step, "step": step, "sphere": k,
                         "x": state[k, 0], "y": state[k, 1], "z": state[k, 2],
                         "vx": state[k, 7], "vy": state[k, 8], "vz": state[k, 9],
                         "image_x": img[k, 0], "image_y": img[k, 1], "image_vx": vimg[k, 0], "image_vy": vimg[k, 1]})
    return rows


def csv_text(rows: list[dict]) -> str:
    text = io.StringIO(newline="")
    fields = list(rows[0]) if rows else ["frame", "sphere"]
    writer = csv.DictWriter(text, fieldnames=fields)
    writer.writeheader()
    for row in rows:
        writer.writerow({k: (json.dumps(v) if isinstance(v, list) else v) for k, v in row.items()})
    return text.getvalue()


def write_frames(out: Path, dean, pred, frames, bg, start: int, q: int, future: int) -> None:
    """frames/pred-XXXX.png (the predicted frames, on the clip's background) and animation.gif (input | ours)."""
    import numpy as np
    from PIL import Image

    from pipeline.dataset import write_png

    (out / "frames").mkdir()
    steps = list(range(1, future + 1))
    rendered = dean.render(pred, steps)
    panels = []
    for step in steps:
        img = rendered[step]
        drawn = (img < 250).any(axis=2, keepdims=True)  # the renderer's spheres on its white
        img = np.where(drawn, img, bg)
        write_png(out / "frames" / f"pred-{start + q - 1 + step:05d}.png", img)
        seen = frames[start + q - 1 + step] if start + q - 1 + step < len(frames) else np.full_like(img, 255)
        panels.append(Image.fromarray(np.concatenate([seen, img], axis=1)))
    panels[0].save(out / "animation.gif", save_all=True, append_images=panels[1:], duration=33, loop=0)


if __name__ == "__main__":
    sys.exit(main())
