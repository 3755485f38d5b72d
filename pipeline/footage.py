"""Footage that is not ours: frames from a folder or a video, a user's camera, and a background.

Our detector and CNN know frames of spheres on white. Another clip's floor may be textured or
coloured and its walls in view, so each frame is put on white first (`on_white`): the pixels that
differ from the clip's background are the spheres. The background is the clip's per-pixel
temporal median (every pixel shows the floor in most frames while the spheres move) or an image
the user gives; a median that is white but for a few blobs is our own white floor. What it needs: a fixed camera, no shadows or reflections that move with the
spheres, spheres that differ from the floor under them by more than `tol` in some channel, and
spheres that do not stay on one spot for most of the clip (else pass --background).
"""

from __future__ import annotations

import json
import re
from pathlib import Path

import cv2
import numpy as np

from pipeline.camera import Camera
from pipeline.errors import ConfigError, DataError

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")
VIDEO_SUFFIXES = (".mp4", ".avi", ".mov", ".mkv", ".webm")
FOREGROUND_TOL = 24  # grey levels: as the detector's plain-background rule (pipeline.detection.foreground)


def natural_key(path: Path):
    """frame-2 before frame-10."""
    return [int(s) if s.isdigit() else s.lower() for s in re.split(r"(\d+)", path.name)]


def read_image(path: Path) -> np.ndarray:
    """An RGB uint8 image, or DataError naming the file."""
    img = cv2.imread(str(path), cv2.IMREAD_COLOR)
    if img is None:
        raise DataError(f"{path}: corrupt or unreadable image")
    return cv2.cvtColor(img, cv2.COLOR_BGR2RGB)


def read_frames(source: Path | str) -> list[np.ndarray]:
    """Every frame of a folder of images (natural order) or of a video OpenCV reads, RGB uint8, one size."""
    source = Path(source)
    if source.is_dir():
        files = sorted((f for f in source.iterdir() if f.suffix.lower() in IMAGE_SUFFIXES), key=natural_key)
        if not files:
            raise DataError(f"{source}: no {'/'.join(s[1:].upper() for s in IMAGE_SUFFIXES)} frames")
        frames, names = [read_image(f) for f in files], [str(f) for f in files]
    elif source.is_file() and source.suffix.lower() in VIDEO_SUFFIXES:
        video = cv2.VideoCapture(str(source))
        frames = []
        while video.isOpened():
            ok, bgr = video.read()
            if not ok:
                break
            frames.append(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB))
        video.release()
        if not frames:
            raise DataError(f"{source}: no frames OpenCV can read")
        names = [f"{source} frame {i}" for i in range(len(frames))]
    elif source.exists():
        raise DataError(f"{source}: neither a folder of frames nor a video ({', '.join(VIDEO_SUFFIXES)})")
    else:
        raise DataError(f"{source}: no such file or folder")
    shape = frames[0].shape
    for name, frame in zip(names, frames):
        if frame.shape != shape:
            raise DataError(f"{name}: {frame.shape[1]}x{frame.shape[0]} px, the first frame is {shape[1]}x{shape[0]}")
    return frames


def video_fps(source: Path | str) -> float | None:
    """A video's frame rate as its container states it; None for a folder of frames or none stated."""
    source = Path(source)
    if not source.is_file():
        return None
    fps = cv2.VideoCapture(str(source)).get(cv2.CAP_PROP_FPS)
    return float(fps) if fps and np.isfinite(fps) and fps > 0 else None


def load_camera(path: Path | str | None, width: int, height: int, default: dict, world: dict):
    """(Camera, distortion coefficients or None, a note): the camera file, or our generator's camera for this
    image size. The file holds the OpenCV model (K, R, t, optional `dist`) or PyBullet's view_matrix and
    projection_matrix, with width and height (an info.json camera block is such a file)."""
    if path is None:
        cam = Camera.from_params({**default, "width": width, "height": height}, world)
        return cam, None, (f"no --camera: assuming the generator's camera for {width}x{height} frames "
                           f"({cam.distance:g} m above the box centre, the box across the image)")
    path = Path(path)
    try:
        block = json.loads(path.read_text())
        block = block.get("camera", block)  # an info.json whole, or its camera block
        cam = Camera.from_json(block)
        dist = np.asarray(block["dist"], dtype=float).ravel() if block.get("dist") is not None else None
    except FileNotFoundError:
        raise DataError(f"{path}: no such camera file") from None
    except (ValueError, KeyError, TypeError) as e:
        raise DataError(f"{path}: not a camera file ({type(e).__name__}: {e})") from None
    if (cam.width, cam.height) != (width, height):
        raise DataError(f"{path}: the camera is {cam.width}x{cam.height} px, the frames {width}x{height}")
    return cam, dist, f"camera: {path}"


def undistort(frames: list[np.ndarray], camera: Camera, dist: np.ndarray | None) -> list[np.ndarray]:
    """Frames as the distortion-free pinhole K would have taken them."""
    if dist is None or not np.any(dist):
        return frames
    maps = cv2.initUndistortRectifyMap(camera.K, dist, None, camera.K, (camera.width, camera.height), cv2.CV_32FC1)
    return [cv2.remap(f, *maps, cv2.INTER_LINEAR) for f in frames]


def background(frames: list[np.ndarray], image: np.ndarray | None = None) -> np.ndarray:
    """The clip's background: `image`, or the per-pixel temporal median of up to 64 evenly spread frames."""
    if image is not None:
        if image.shape != frames[0].shape:
            raise ConfigError(f"--background: {image.shape[1]}x{image.shape[0]} px, the frames "
                              f"{frames[0].shape[1]}x{frames[0].shape[0]}")
        return image
    picks = np.unique(np.linspace(0, len(frames) - 1, min(len(frames), 64)).round().astype(int))
    return np.median(np.stack([frames[i] for i in picks]), axis=0).round().astype(np.uint8)


def is_plain_white(bg: np.ndarray) -> bool:
    """A white floor, as our generator draws it: 90% of the background white (the rest: spheres that rested
    through half the clip, which a white background keeps and a median would erase)."""
    return bool((bg >= 255 - FOREGROUND_TOL).all(axis=2).mean() >= 0.9)


def on_white(frame: np.ndarray, bg: np.ndarray, tol: int = FOREGROUND_TOL) -> np.ndarray:
    """The frame's spheres on white: pixels within `tol` of the background in every channel become white;
    holes inside a sphere's silhouette (where it matches the floor under it) are filled."""
    moving = (np.abs(frame.astype(np.int16) - bg.astype(np.int16)).max(axis=2) > tol).astype(np.uint8)
    moving = cv2.morphologyEx(moving, cv2.MORPH_OPEN, np.ones((3, 3), np.uint8))  # specks (odd: no shift)
    padded = cv2.copyMakeBorder(moving, 1, 1, 1, 1, cv2.BORDER_CONSTANT, value=0)
    cv2.floodFill(padded, None, (0, 0), 2)  # the background reachable from outside every silhouette
    solid = padded[1:-1, 1:-1] != 2
    return np.where(solid[..., None], frame, np.uint8(255))


def crop_for(meta: dict, camera: Camera, trained: Camera) -> dict:
    """A checkpoint's meta with its CNN crop (frame pixels) at this camera's scale: the crop covers the metres
    of floor it covered in training (`trained`: the generator's camera), so the spheres keep their size in it."""
    if not int(meta["crop"]):
        return meta
    return {**meta, "crop": int(round(int(meta["crop"]) * camera.pixels_per_metre / trained.pixels_per_metre))}


def launched(start: int, launch: int | None) -> int | None:
    """Frames from the launch to a window's first frame; None where unknown or the window starts before it."""
    return None if launch is None or start < launch else start - launch


def predict_windows(dean, frames: list[np.ndarray], q: int, steps: int, starts, batch: int = 16, launch=None):
    """(start, Prediction) of ours for each window start, in order (`launch`: the frame the spheres were launched
    in, without spin; None: unknown, `Deanimator.predict`). Overlapping windows share their work:
    each flow between consecutive frames and our detections in each frame are made once and kept while a
    window still reads them (memory stays flat over a clip of any length), and `batch` windows at a time
    share one CNN pass (`Deanimator.predict_many`: its probabilities differ from one window's pass by float32
    rounding, ~1e-8 relative)."""
    from pipeline.deanimate import start_flows
    from pipeline.detection import detect

    flows, found = {}, {}
    needs_flow = dean.meta["kind"] != "buffer"
    starts = list(starts)
    for c in range(0, len(starts), batch):
        chunk = starts[c:c + batch]
        for cache in (flows, found):
            for a in [a for a in cache if a < chunk[0]]:
                del cache[a]
        pending = {a: start_flows(frames[a:a + 2], dean.flow, dean.params["flow"], dean.spynet, forward=[0])
                   for a in sorted({s + i for s in chunk for i in range(q - 1)}) if needs_flow and a not in flows}
        for i in sorted({s + i for s in chunk for i in range(q)}):  # while Farnebäck runs on the worker threads
            if i not in found:
                found[i] = detect(frames[i])
        for a, collect in pending.items():
            flows[a] = collect()[0][0]
        windows = [(frames[s:s + q], ([flows[s + i] for i in range(q - 1)] if needs_flow else [],
                                      {i: found[s + i] for i in range(q)})) for s in chunk]
        firsts = [launched(s, launch) for s in chunk]
        yield from zip(chunk, dean.predict_many(windows, steps, firsts))
