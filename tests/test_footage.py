"""Footage that is not ours, and `vda predict` run as a user runs it (the installed console script)."""

from __future__ import annotations

import json
import shutil
import subprocess

import cv2
import numpy as np
import pytest

from pipeline.camera import Camera
from pipeline.dataset import load_simulation, sim_dirs, write_png
from pipeline.detection import detect
from pipeline.errors import DataError
from pipeline.footage import background, load_camera, on_white, read_frames
from pipeline.generate import render_background, simulate
from pipeline.proposals import sphere_circles
from tests.conftest import BIN, composed, stage_env


@pytest.fixture(scope="module")
def perspective():
    """One simulation through the perspective camera over the checker floor (conf/camera/perspective.yaml)."""
    params = composed(["camera=perspective"])
    return params, simulate(params, "mass", "test", 1), render_background(params)  # its spheres never stop


def test_perspective_silhouettes_give_the_spheres(perspective):
    params, (info, states, frames, masks), empty = perspective
    cam = Camera.from_json(info["camera"])
    assert cam.wide and not Camera.from_params(composed()["camera"], params["world"]).wide
    radii = np.array([info[str(k)]["radius"] for k in range(info["num_balls"])])
    seen, fixed = [], []
    for j in range(0, len(frames), 6):
        white = on_white(frames[j], empty)
        found = detect(white)
        assert len(found) == 3
        true = np.column_stack([cam.project(states[:, j, :3]), cam.sphere_radius_px(radii)])
        order = [np.argmin(np.hypot(*(found[:, :2] - c[:2]).T)) for c in true]
        ours = sphere_circles(white, found, cam)[order]
        seen.append(np.abs(found[order] - true).max(axis=0))
        fixed.append(np.abs(ours - true).max(axis=0))
    seen, fixed = np.max(seen, axis=0), np.max(fixed, axis=0)
    assert fixed[:2].max() < 0.3 and fixed[2] < 0.3  # the centre target; the radius to the mesh's 0.3 px
    assert seen[2] > 2 * fixed[2]  # the outline alone: the ellipse's size, up to ~9% large off the axis


def test_median_background_puts_the_spheres_on_white(perspective):
    _, (_, _, frames, masks), empty = perspective
    bg = background(frames)
    assert np.abs(bg.astype(int) - empty).max(axis=2).mean() < 2  # the spheres move: the median is the floor
    for j in (5, 30, 55):
        fg = (on_white(frames[j], bg) != 255).any(axis=2)
        iou = (fg & (masks[j] > 0)).sum() / (fg | (masks[j] > 0)).sum()
        assert iou > 0.97


def test_camera_files(tmp_path, perspective):
    params, (info, *_), _ = perspective
    cam = Camera.from_json(info["camera"])
    gl = {k: info["camera"][k] for k in ("width", "height", "view_matrix", "projection_matrix")}
    from_gl = Camera.from_json(gl)  # PyBullet's matrices alone give the OpenCV model back
    np.testing.assert_allclose(from_gl.K, cam.K, atol=1e-9)
    np.testing.assert_allclose(from_gl.R, cam.R, atol=1e-12)
    np.testing.assert_allclose(from_gl.t, cam.t, atol=1e-12)
    (tmp_path / "cam.json").write_text(json.dumps(gl))
    assert load_camera(tmp_path / "cam.json", 256, 256, params["camera"], params["world"])[0].K[0, 0] == \
        pytest.approx(cam.K[0, 0])
    with pytest.raises(DataError, match=r"cam.json: the camera is 256x256 px, the frames 128x128"):
        load_camera(tmp_path / "cam.json", 128, 128, params["camera"], params["world"])
    tilted = dict(info["camera"], R=(cv2.Rodrigues(np.array([0.3, 0.0, 0.0]))[0] @ cam.R).tolist())  # 0.3 rad
    (tmp_path / "tilted.json").write_text(json.dumps(tilted))
    with pytest.raises(DataError, match=r"tilted.json: .*17.19 deg off vertical"):
        load_camera(tmp_path / "tilted.json", 256, 256, params["camera"], params["world"])


def test_read_frames_refuses_what_it_cannot_use(tmp_path):
    clip = tmp_path / "clip"
    clip.mkdir()
    for i in (10, 2, 1):
        write_png(clip / f"f{i}.png", np.full((8, 8, 3), i, np.uint8))
    assert [int(f[0, 0, 0]) for f in read_frames(clip)] == [1, 2, 10]  # natural order
    write_png(clip / "f11.png", np.zeros((9, 8, 3), np.uint8))
    with pytest.raises(DataError, match=r"f11.png: 8x9 px, the first frame is 8x8"):
        read_frames(clip)
    (clip / "f11.png").write_bytes(b"\x89PNG\r\n\x1a\n not really")
    with pytest.raises(DataError, match=r"f11.png: corrupt or unreadable image"):
        read_frames(clip)
    with pytest.raises(DataError, match=r"nothing: no such file or folder"):
        read_frames(tmp_path / "nothing")


# ------------------------------------------------------------------ the console script


def vda(*args, cwd) -> subprocess.CompletedProcess:
    return subprocess.run([str(BIN / "vda"), *map(str, args)], cwd=cwd, env=stage_env(), capture_output=True,
                          text=True)


@pytest.fixture(scope="module")
def clip(smoke_repo, tmp_path_factory):
    """A smoke-profile test simulation's frames as a user's folder, with the truth."""
    sim = load_simulation(sim_dirs(smoke_repo / "data/sims/mass/test")[0])
    folder = tmp_path_factory.mktemp("clip") / "frames"
    folder.mkdir()
    for i, frame in enumerate(sim.frames):
        write_png(folder / f"frame_{i}.png", frame)
    return folder, sim


def check_state(out, sim, start: int, q: int, tol_px: float):
    state = json.loads((out / "state.json").read_text())
    true = sim.positions_px()[:, start + q - 1]
    found = np.array([[s["image_x"], s["image_y"]] for s in state["spheres"]])
    assert len(found) == sim.states.shape[0]
    err = [np.hypot(*(found - c).T).min() for c in true]
    assert max(err) < tol_px, err
    world = np.array([[s["x"], s["y"]] for s in state["spheres"]])
    err_m = [np.hypot(*(world - p).T).min() for p in sim.states[:, start + q - 1, :2]]
    assert max(err_m) < tol_px / sim.camera.pixels_per_metre
    return state


def test_vda_predict_on_a_folder_and_on_a_video(smoke_repo, clip, tmp_path):
    folder, sim = clip
    help_text = vda("--help", cwd=smoke_repo).stdout
    assert "predict" in help_text
    out = tmp_path / "out"
    r = vda("predict", folder, "--setting", "mass", "--start", 5, "--launch", 0, "--future", 6, "--output", out,
            cwd=smoke_repo)  # the generator's clip: launched without spin in its first frame
    assert r.returncode == 0, r.stderr
    assert "assuming the generator's camera for 128x128 frames" in r.stderr
    state = check_state(out, sim, 5, 3, 0.5)
    s = state["spheres"][0]
    assert len(s["probabilities"]) == 3 and s["label"] in (0, 1, 2) and s["mass"] > 0 and len(s["colour"]) == 3
    rows = (out / "trajectory.csv").read_text().splitlines()
    assert len(rows) == 1 + 3 * 7 and rows[0].startswith("frame,step,sphere,x,y,z")
    assert len(list((out / "frames").glob("pred-*.png"))) == 6 and (out / "animation.gif").stat().st_size > 0

    video = tmp_path / "clip.mp4"  # MPEG-4: lossy, as a user's footage
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 30, (128, 128))
    for f in sorted(folder.iterdir(), key=lambda p: int(p.stem.split("_")[1])):
        writer.write(cv2.imread(str(f)))
    writer.release()
    r = vda("predict", video, "--setting", "mass", "--start", 5, "--no-render", "--output", tmp_path / "v",
            cwd=smoke_repo)
    assert r.returncode == 0, r.stderr
    check_state(tmp_path / "v", sim, 5, 3, 1.0)
    assert not (tmp_path / "v" / "frames").exists()

    r = vda("predict", folder, "--setting", "mass", "--all-windows", "--no-render", "--output", tmp_path / "all",
            cwd=smoke_repo)
    assert r.returncode == 0, r.stderr
    windows = (tmp_path / "all" / "windows.csv").read_text().splitlines()
    assert len(windows) - 1 >= 3 * (len(sim.frames) - 2) - 3  # one row per window and sphere (found)


def test_vda_predict_refuses_bad_input(smoke_repo, clip, tmp_path):
    folder, sim = clip
    bad = tmp_path / "bad"
    bad.mkdir()
    for i in range(6):
        shutil.copy(folder / f"frame_{i}.png", bad)
    (bad / "frame_3.png").write_bytes(b"broken")
    mixed = tmp_path / "mixed"
    shutil.copytree(bad, mixed)
    write_png(mixed / "frame_3.png", np.full((96, 128, 3), 255, np.uint8))
    camera = tmp_path / "camera.json"
    camera.write_text(json.dumps(Camera.top_down(256, 256, 100.0).to_json()))
    cases = [
        ([mixed], "frame_3.png: 128x96 px, the first frame is 128x128"),
        ([folder, "--camera", camera], "camera.json: the camera is 256x256 px, the frames 128x128"),
        ([bad], "frame_3.png: corrupt or unreadable image"),
        ([folder, "--start", 999], "--start: 999 leaves no 3 buffer frames"),
        ([folder, "--q", 1], "--q: needs at least 2 buffer frames"),
        ([folder, "--launch", 999], "--launch: 999 is not a frame"),
        ([folder, "--camera", smoke_repo / "params.yaml"], "params.yaml: not a camera file"),
        ([folder, "--model", smoke_repo / "params.yaml"], "params.yaml: not a readable checkpoint"),
        ([folder, "--model", smoke_repo / "models/friction/farneback/buffer_flow/model.pt"],
         "checkpoint is for setting 'friction', not 'mass'"),
    ]
    for args, message in cases:
        out = tmp_path / "out"
        r = vda("predict", *args, "--setting", "mass", "--output", out, cwd=smoke_repo)
        assert r.returncode == 2, (args, r.stderr)
        errors = [line for line in r.stderr.splitlines() if line.startswith("error:")]
        assert len(errors) == 1 and message in errors[0], (args, r.stderr)
        assert not out.exists() and not (tmp_path / "out.tmp").exists()
    r = vda("predict", folder, "--setting", "nosuch", "--output", tmp_path / "o", cwd=smoke_repo)
    assert r.returncode == 2 and "setting: unknown setting 'nosuch'" in r.stderr


def test_vda_predict_on_an_empty_table(smoke_repo, tmp_path):
    empty = tmp_path / "empty"
    empty.mkdir()
    for i in range(4):
        write_png(empty / f"{i}.png", np.full((128, 128, 3), 255, np.uint8))
    r = vda("predict", empty, "--setting", "mass", "--output", tmp_path / "out", cwd=smoke_repo)
    assert r.returncode == 0, r.stderr
    assert json.loads((tmp_path / "out" / "state.json").read_text())["spheres"] == []
    assert "no spheres found" in r.stderr


def test_vda_predict_on_perspective_frames_over_a_checker_floor(smoke_repo, tmp_path):
    """The smoke model (trained on the generator's white 128 px frames) on 256 px frames of the perspective camera."""
    params = composed(["camera=perspective"])  # 256 px: the smoke model reads a crop of the same metres
    info, states, frames, _ = simulate(params, "mass", "test", 0)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, frame in enumerate(frames):
        write_png(folder / f"{i}.png", frame)
    (tmp_path / "camera.json").write_text(json.dumps(info["camera"]))
    write_png(tmp_path / "empty.png", render_background(params))
    r = vda("predict", folder, "--setting", "mass", "--camera", tmp_path / "camera.json", "--background",
            tmp_path / "empty.png", "--start", 4, "--no-render", "--output", tmp_path / "out", cwd=smoke_repo)
    assert r.returncode == 0, r.stderr
    cam = Camera.from_json(info["camera"])
    state = json.loads((tmp_path / "out" / "state.json").read_text())
    found = np.array([[s["image_x"], s["image_y"], s["radius"]] for s in state["spheres"]])
    assert len(found) == 3
    for k in range(3):
        true = cam.project(states[k, 6, :3])
        err = np.hypot(*(found[:, :2] - true).T)
        assert err.min() < 0.3, err
        assert found[err.argmin(), 2] == pytest.approx(info[str(k)]["radius"], rel=0.02)


def test_windows_that_share_their_work_predict_the_same(params):
    """predict_windows (vda predict --all-windows) against one prediction at a time: the same proposals, labels
    and rollouts; the CNN's probabilities to float32 rounding (a pass over more proposals sums in another order)."""
    from pipeline.cnn import build_model
    from pipeline.deanimate import Deanimator
    from pipeline.footage import predict_windows
    from pipeline.scene import label_table

    q, tr = int(params["buffer"]["q"]), params["train"]
    labels = label_table("mass", params["world"])
    meta = {"kind": "buffer_flow", "crop": int(tr["crop"]), "size": int(tr["size"]), "labels": labels}
    cnn = build_model(3 * q + 2 * (q - 1), len(labels)).eval()
    info, _, frames, _ = simulate(params, "mass", "val", 0)
    dean = Deanimator(cnn, meta, params, Camera.from_json(info["camera"]), 30, "farneback", "ours")
    starts = range(0, 12)
    shared = list(predict_windows(dean, frames, q, 5, starts))
    assert [s for s, _ in shared] == list(starts)
    for s, pred in shared:
        alone = dean.predict(frames[s:s + q], 5)
        np.testing.assert_array_equal(pred.states, alone.states)
        np.testing.assert_array_equal(pred.circles, alone.circles)
        np.testing.assert_array_equal(pred.labels, alone.labels)
        np.testing.assert_allclose(pred.probs, alone.probs, rtol=1e-5, atol=1e-7)
