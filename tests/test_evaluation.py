"""Physics round trip, checkpoints, the de-animation of real rendered frames."""

import numpy as np
import pytest
import torch

from pipeline.camera import Camera
from pipeline.cnn import build_model, load_checkpoint, save_checkpoint
from pipeline.cnn_inputs import flow_boxes, proposal_input
from pipeline.deanimate import Deanimator, renderer_calibration, start_flows
from pipeline.errors import DataError
from pipeline.dataset import load_simulation, write_simulation
from pipeline.evidence import friction_likelihood
from pipeline.launch import launch_deceleration, launch_speed, launch_spin
from pipeline.evaluation import (CONDITIONS, SLIP_SPEED, TRUE_SPINS, Score, StepErrors, conditions, contact_speed,
                                 score_window)
from pipeline.generate import simulate
from pipeline.motion import Replay, buffer_motion, our_velocity
from pipeline.physics import Ball, World, rolling_spin
from pipeline.scene import label_table
from pipeline.spynet import SpyNet
from tests.conftest import composed


@pytest.fixture(scope="module")
def sims():
    params = composed(["camera.width=256", "camera.height=256"])
    return params, [simulate(params, "mass", "val", i) for i in range(4)]


def test_rollout_from_the_true_state_reproduces_the_trajectory(sims):
    """The one world builder: from a stored state, 20 frames on, within 0.01 px on average."""
    params, runs = sims
    errors = []
    for info, states, _, _ in runs:
        cam = Camera.from_json(info["camera"])
        balls = [Ball.from_json(info[str(i)]) for i in range(info["num_balls"])]
        for t in (3, 15, 30):
            with World(params["world"], cam, balls, info["fps"]) as world:
                s = states[:, t]
                world.reset(s[:, 0:3], s[:, 7:10], s[:, 10:13], s[:, 3:7])
                rolled = []
                for _ in range(20):
                    world.step_frame()
                    rolled.append(world.state())
            rolled = np.stack(rolled, axis=1)
            errors.append(np.abs(cam.project(rolled[..., :3]) - cam.project(states[:, t + 1:t + 21, :3])).sum(-1))
    errors = np.concatenate(errors)  # (spheres, 20)
    assert errors.mean() <= 0.01, errors.mean()
    assert np.median(errors[:, -1]) < 1e-6  # most rollouts are exact; contacts that persist drift slightly


def test_a_world_only_simulated_moves_its_spheres_by_the_same_bits_as_a_rendered_one(sims):
    """Simulate-only worlds run on clients without PyBullet's renderer plugin (cheaper bodies); the generator's
    worlds keep it. Both must move the spheres alike, bit for bit, through rolls, slides and collisions."""
    params, runs = sims
    for info, states, _, _ in runs:
        cam = Camera.from_json(info["camera"])
        balls = [Ball.from_json(info[str(i)]) for i in range(info["num_balls"])]
        rolled = {}
        for segments in (32, 0, 32, 0):  # each kind twice: reused clients too
            with World(params["world"], cam, balls, info["fps"], segments) as world:
                s = states[:, 1]
                world.reset(s[:, 0:3], s[:, 7:10], s[:, 10:13], s[:, 3:7])
                for _ in range(40):
                    world.step_frame()
                end = world.state()
            assert np.array_equal(rolled.setdefault(segments, end), end)
        assert np.array_equal(rolled[0], rolled[32])


def test_conditions_tell_the_slide_from_the_roll_and_find_the_collisions(sims):
    """Spheres start without spin: at the first window a fast one still slides, by the last it rolls unless it has
    just collided; a wall's bounce (the velocity reversed in one frame) is a collision where it happens."""
    params, runs = sims
    q, future, seen = 3, 20, {"slide": 0, "roll": 0, "bounce": 0}
    for info, states, _, _ in runs:
        radii = np.array([info[str(i)]["radius"] for i in range(info["num_balls"])])
        speed = np.linalg.norm(states[:, :, 7:9], axis=-1)
        first = conditions(states, radii, 0, q, future)
        fast = speed[:, q] > 1.5  # from a standing spin, still sliding 0.1 s later (slip = v - 2.5 mu g t > 0.27 m/s)
        assert first["slipping"][fast & ~first["collision_buffer"]].all()
        seen["slide"] += int(fast.sum())
        t = info["num_frames"] - 1 - q - future
        last = conditions(states, radii, t, q, future)
        calm = (np.linalg.norm(np.diff(states[:, :t + q + 1, 7:9], axis=1), axis=-1) <= 0.3).all(axis=1)  # never struck
        assert not last["slipping"][calm].any()  # 1.4 s of lateral friction: rolled long before
        seen["roll"] += int(calm.sum())
        flips = np.argwhere((np.sign(states[:, 1:, 7:9]) != np.sign(states[:, :-1, 7:9])).any(-1)
                            & (np.linalg.norm(np.diff(states[:, :, 7:9], axis=1), axis=-1) > 0.5))
        for ball, k in flips:  # a bounce between frames k and k + 1
            if 1 <= k - 1 <= info["num_frames"] - 1 - q - future:
                assert conditions(states, radii, k - 1, q, future)["collision_buffer"][ball]  # inside t+1 .. t+q
            if k - q >= 0 and k - q + q + future < info["num_frames"]:
                assert conditions(states, radii, k - q, q, future)["collision_horizon"][ball]
                seen["bounce"] += 1
        assert (first["start"] == 0).all() and (last["start"] == t // 10 * 10).all()
    assert min(seen.values()) > 0, seen  # the scenes hold every case


def checkpoint(tmp_path, setting="mass", kind="buffer_flow"):
    params = composed()
    model = build_model(13, 3)
    path = tmp_path / "model.pt"
    save_checkpoint(path, model, {"setting": setting, "flow": "farneback", "input": kind, "kind": kind, "q": 3, "channels": 13,
                                  "crop": 128, "size": 64, "labels": label_table(setting, params["world"])})
    return path


def test_a_windows_error_is_the_mean_over_its_spheres_and_its_sd_is_over_windows():
    """Eq. 4.16: a window's error is the mean over its spheres; the thesis's SD (Table 5.5) spreads those, so one
    sphere's failure weighs a third of its window's there, where over spheres it stands alone."""
    params = composed()
    cam = Camera.from_params(params["camera"], params["world"])
    future, tags = 2, {name: np.zeros(3) for name in CONDITIONS}
    states = np.zeros((future + 1, 3, 13))
    states[..., 0:3] = [[-0.2, 0.1, 0.07], [0.0, 0.0, 0.07], [0.3, -0.2, 0.07]]
    states[..., 7:10] = [0.5, -0.2, 0.0]
    pos = np.swapaxes(cam.project(states[..., 0:3]), 0, 1)  # (N, steps + 1, 2)
    vel = np.swapaxes(cam.velocity_to_pixels(states[..., 0:3], states[..., 7:10], 30), 0, 1)
    errors = StepErrors(future)
    for off in ([[1.0, 0.0], [0.0, 2.0], [-20.0, 10.0]], [[1.0, 0.0], [0.0, -1.0], [0.5, 0.5]]):
        errors.add(cam, 30, states, pos + np.array(off)[:, None], vel + np.array(off)[:, None] / 10, tags)
    errors.add(cam, 30, states[:, :0], pos[:0], vel[:0], {name: np.zeros(0) for name in CONDITIONS})  # none: nothing
    got = errors.summary()["position_error"]["2"]
    per_sphere = np.array([1.0, 2.0, 30.0, 1.0, 1.0, 1.0])
    assert got["mean"] == pytest.approx(per_sphere.mean()) and got["sd"] == pytest.approx(per_sphere.std())
    assert got["window_mean"] == pytest.approx(6.0) and got["window_sd"] == pytest.approx(5.0)  # windows 11 and 1
    assert errors.summary()["velocity_error"]["1"]["window_sd"] == pytest.approx(0.5)
    assert got["window_sd"] < got["sd"]


def test_the_labels_and_the_step_1_errors_are_broken_down_by_the_same_conditions():
    """`label_accuracy_by` and `step1_error_by` (what the Targets say is left) split the matched spheres by their
    `conditions`, in the order the errors hold them: each group's accuracy and errors are its own spheres'."""
    params = composed()
    cam = Camera.from_params(params["camera"], params["world"])
    states = np.zeros((21, 3, 13))  # 20 future steps, at rest
    states[..., 0:3] = [[-0.2, 0.1, 0.07], [0.0, 0.0, 0.07], [0.3, -0.2, 0.07]]
    pos = np.swapaxes(cam.project(states[..., 0:3]), 0, 1)
    vel = np.swapaxes(cam.velocity_to_pixels(states[..., 0:3], states[..., 7:10], 30), 0, 1)
    score = Score(20)
    for off, collided, hits in (([[1.0, 0.0], [0.0, 2.0], [4.0, 4.0]], [False, False, True], [True, True, False]),
                                ([[0.5, 0.0], [0.0, 0.0], [6.0, 0.0]], [False, True, True], [True, False, False])):
        tags = {name: np.zeros(3, bool) for name in CONDITIONS}
        tags["collision_buffer"] = np.array(collided)
        score.errors.add(cam, 30, states, pos + np.array(off)[:, None], vel, tags)
        score.label_hits += hits
        score.told += [not c for c in collided[:2]] + [True]  # ours' own evidence, not a truth tag
    score.recon.append(0.0)
    m = score.metrics(1.0)
    by = m["label_accuracy_by"]["collision_buffer"]
    assert by["true"] == {"accuracy": 0.0, "n": 3} and by["false"] == {"accuracy": 1.0, "n": 3}
    assert m["label_accuracy_by"]["motion_tells"] == {"true": {"accuracy": 0.6, "n": 5},
                                                      "false": {"accuracy": 0.0, "n": 1}}
    assert by["true"]["n"] * by["true"]["accuracy"] + by["false"]["n"] * by["false"]["accuracy"] == \
        pytest.approx(m["label_accuracy"] * m["matched_spheres"])
    step1 = m["step1_error_by"]["position"]["collision_buffer"]
    assert step1["true"]["mean"] == pytest.approx((8.0 + 0.0 + 6.0) / 3) and step1["false"]["mean"] == pytest.approx(
        (1.0 + 2.0 + 0.5) / 3)
    assert m["step1_error_by"]["velocity"]["collision_buffer"]["true"]["mean"] == pytest.approx(0.0)


def test_equal_checkpoints_are_equal_files(tmp_path):
    """The same weights and an equal meta, whatever objects it shares, give the same bytes (DVC hashes them)."""
    import copy
    labels = label_table("mass", composed()["world"])  # every label shares one colour list
    model = build_model(13, 3)
    meta = {"setting": "mass", "flow": "farneback", "input": "buffer_flow", "kind": "buffer_flow", "q": 3,
            "channels": 13, "crop": 128, "size": 64}
    for name, rows in (("shared", labels), ("copied", [copy.deepcopy(row) for row in labels])):
        (tmp_path / name).mkdir()
        save_checkpoint(tmp_path / name / "model.pt", model, {**meta, "labels": rows})
    assert (tmp_path / "shared" / "model.pt").read_bytes() == (tmp_path / "copied" / "model.pt").read_bytes()


def test_checkpoint_round_trip(tmp_path):
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")
    assert meta["labels"][2]["mass"] == 0.6 and model(torch.zeros(1, 13, 64, 64)).shape == (1, 3)


def test_checkpoint_for_another_setting_or_input_is_refused(tmp_path):
    path = checkpoint(tmp_path)
    with pytest.raises(DataError, match="model.pt: checkpoint is for setting 'mass', not 'friction'"):
        load_checkpoint(path, "friction", "buffer_flow")
    with pytest.raises(DataError, match="checkpoint is for input 'buffer_flow', not 'flow'"):
        load_checkpoint(path, "mass", "flow")
    path.write_bytes(b"garbage")
    with pytest.raises(DataError, match="model.pt: not a readable checkpoint"):
        load_checkpoint(path, "mass", "buffer_flow")
    with pytest.raises(DataError, match="missing"):
        load_checkpoint(tmp_path / "none.pt", "mass", "buffer_flow")


@pytest.mark.parametrize("estimator", ["ours", "thesis"])
def test_deanimation_of_rendered_frames(sims, tmp_path, estimator):
    """Perception and rollout on real frames: positions at t+q+1 within a few pixels for matched spheres."""
    params, runs = sims
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")
    info, states, frames, _ = runs[0]
    cam = Camera.from_json(info["camera"])
    d = Deanimator(model, meta, params, cam, info["fps"], "farneback", estimator)
    pred = d.predict([frames[11], frames[12], frames[13]], 5)
    assert pred.states.shape[0] == 6 and set(pred.timings) == {"flow", "detection", "cnn", "physics"}
    assert 0 < pred.elapsed <= sum(pred.timings.values()) + 1e-3  # ours overlaps flow and detection
    if estimator == "thesis":  # the CNN's label as it is; ours weighs it by the evidence
        np.testing.assert_array_equal(pred.labels, pred.cnn_labels)
    true = cam.project(states[:, 13:19, :3])
    errors = []
    for k in range(pred.circles.shape[1]):
        g = np.argmin(np.hypot(*(true[:, 0] - pred.circles[-1, k, :2]).T))
        errors.append(np.abs(cam.project(pred.states[1, k, :3]) - true[g, 1]).sum())
    # The thesis's flow-at-centre velocity can be pixels off (its eq. 3.14 is a backward difference).
    assert len(errors) >= 2 and max(errors) < (3.0 if estimator == "ours" else 10.0), errors
    recon = d.render(pred, [0])[0]
    assert recon.shape == frames[13].shape


def test_ours_recovers_the_spheres_own_radius_and_colour(sims, tmp_path):
    """The renderer draws a sphere ~0.4% small and shaded to ~0.8 of its colour; with `evaluate.calibrate` ours
    divides both out: on rendered val frames the radius is no longer biased and the colour is within 0.01."""
    params, runs = sims
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")
    ratio, shading = renderer_calibration(Camera.from_json(runs[0][0]["camera"]), params["world"], 30,
                                          int(params["camera"]["sphere_segments"]))
    assert 0.99 < ratio < 0.999 and np.all((0.7 < shading) & (shading < 0.9)), (ratio, shading)
    errors = {False: [], True: []}
    for calibrate in errors:
        p = {**params, "evaluate": {**params["evaluate"], "calibrate": calibrate}}
        for info, states, frames, _ in runs:
            cam = Camera.from_json(info["camera"])
            d = Deanimator(model, meta, p, cam, info["fps"], "farneback", "ours")
            pred = d.predict([frames[11], frames[12], frames[13]], 1)
            true = cam.project(states[:, 13, :3])
            for k, ball in enumerate(pred.balls):
                g = int(np.argmin(np.hypot(*(true - pred.circles[-1, k, :2]).T)))
                truth = Ball.from_json(info[str(g)])
                r_px = float(cam.sphere_radius_px(truth.radius, states[g, 13, 2]))
                errors[calibrate].append([pred.circles[-1, k, 2] - r_px, *(np.array(ball.color) - truth.color)])
    before, after = np.array(errors[False]), np.array(errors[True])
    assert before[:, 0].mean() < -0.05 and np.all(before[:, 1:] < -0.03)  # as seen: small and dark
    assert abs(after[:, 0].mean()) < 0.02 and np.abs(after[:, 0]).mean() < np.abs(before[:, 0]).mean(), after[:, 0]
    assert np.abs(after[:, 1:]).max() < 0.01, after[:, 1:]


def test_our_labels_weigh_the_cnn_by_the_motion_and_the_size_in_mass_friction():
    """Labels 3k + i (k: rolling friction, i: radius); the CNN is torn on the friction and, for the
    second sphere, leans to the wrong radius."""
    params = composed()
    cam = Camera.from_params(params["camera"], params["world"])
    labels = label_table("mass_friction", params["world"])
    meta = {"kind": "buffer_flow", "crop": 128, "size": 48, "labels": labels}
    ours, thesis = (Deanimator(build_model(13, 6), meta, params, cam, 30, "farneback", e) for e in ("ours", "thesis"))
    r_px = float(cam.sphere_radius_px(0.07, 0.07))
    high = ours.replay.rolling_decelerations(np.array([r_px]))[0, 1]
    t = np.arange(3.0)[:, None]
    rolling_high = 60 + 6 * np.array([1.0, 0.0]) * t - 0.5 * high * np.array([1.0, 0.0]) * t**2
    rolling_low = 150 + 6 * np.array([0.0, 1.0]) * t
    circles = np.concatenate([np.stack([rolling_high, rolling_low], axis=1), np.full((3, 2, 1), r_px)], axis=-1)
    colours = np.tile(0.8 * np.array(labels[0]["color"]), (2, 1))  # the setting's one colour, shaded
    probs = np.zeros((2, 6))
    probs[0, [1, 4]] = [0.6, 0.4]             # radius 0.07 sure, friction wrong way round
    probs[1, [0, 1, 4]] = [0.55, 0.2, 0.25]   # and a radius of 0.04 more likely than the 0.07 measured
    np.testing.assert_array_equal(thesis.label(probs, circles, colours)[0], [1, 0])
    np.testing.assert_array_equal(ours.label(probs, circles, colours)[0], [4, 1])  # high, then low and the size seen


def test_the_expected_error_decision_takes_the_median_rollout_not_the_likeliest():
    """`evaluate.decision: expected` in PyBullet: a rolling sphere whose label is one of three rolling frictions,
    the lowest likeliest (0.4 / 0.25 / 0.35), stops where the middle one says (the median of where the three
    leave it, nearest in expectation); of two labels the likelier wins; a sure sphere costs one rollout."""
    params = composed()
    params["evaluate"]["decision"] = "expected"
    cam = Camera.from_params(params["camera"], params["world"])
    base = label_table("friction", params["world"])[0]
    labels = [dict(base, label=n, rolling_friction=c) for n, c in enumerate((0.0001, 0.005, 0.01))]
    meta = {"kind": "buffer_flow", "crop": 128, "size": 48, "labels": labels}
    d = Deanimator(build_model(13, 3), meta, params, cam, 30, "farneback", "ours")
    r = float(labels[0]["radius"])
    start = np.array([[-0.35, 0.1, r], [0.2, -0.3, r]])
    velocities = np.array([[0.6, 0.0, 0.0], [0.0, 0.3, 0.0]])
    radii = np.full(2, r)
    balls = d.balls(np.array([0, 2]), radii, np.tile(labels[0]["color"], (2, 1)))
    spins = rolling_spin(velocities, radii)
    apart = {j: d.rollout([d.relabel(b, j) for b in balls], start, velocities, spins, 20)[0] for j in range(3)}
    ends = [cam.project(apart[j][-1, 0, :3])[0] for j in range(3)]
    assert ends[0] > ends[1] + 1 > ends[2] + 2, ends  # each friction leaves the first sphere somewhere else

    three = np.array([[0.4, 0.25, 0.35], [0.0, 0.0, 1.0]])
    chosen, states = d.decide(balls, three, start, velocities, spins, 20)
    assert [b.label for b in chosen] == [1, 2]
    np.testing.assert_array_equal(states[:, 0], apart[1][:, 0])
    two = np.array([[0.55, 0.0, 0.45], [0.0, 0.0, 1.0]])
    assert [b.label for b in d.decide(balls, two, start, velocities, spins, 20)[0]] == [0, 2]
    sure = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, 1.0]])
    chosen, states = d.decide(balls, sure, start, velocities, spins, 20)
    assert [b.label for b in chosen] == [0, 2]
    np.testing.assert_array_equal(states, d.rollout(balls, start, velocities, spins, 20)[0])


def test_spynet_in_the_boxes_the_cnn_reads_gives_the_cnns_inputs_of_whole_frames(sims):
    """Ours runs SpyNet's finest level only around its proposals (flow_boxes): the CNN's inputs are
    the same arrays as from the whole frames' flows, on rendered frames of several windows."""
    params, runs = sims
    torch.manual_seed(0)
    spynet = SpyNet(levels=int(params["flow"]["spynet"]["levels"])).eval()
    meta = {"kind": "buffer_flow", "crop": 128, "size": 48, "labels": label_table("mass", params["world"])}
    info, _, frames, _ = runs[1]
    d = Deanimator(build_model(13, len(meta["labels"])), meta, params, Camera.from_json(info["camera"]), info["fps"],
                   "spynet", "ours", spynet)
    compared = 0
    for t in (0, 12, 30):
        window = frames[t + 1:t + 4]
        circles = d.predict(window, 1).circles
        whole, _ = start_flows(window, "spynet", params["flow"], d.spynet, forward=[0, 1])()
        boxed, _ = start_flows(window, "spynet", params["flow"], d.spynet, forward=[0, 1])(flow_boxes(circles, 256, 256))
        assert not np.array_equal(whole[0], boxed[0])
        for k in range(circles.shape[1]):
            np.testing.assert_array_equal(proposal_input(window, [boxed[0], boxed[1]], circles[:, k], "buffer_flow", 128, 48),
                                          proposal_input(window, [whole[0], whole[1]], circles[:, k], "buffer_flow", 128, 48))
            compared += 1
    assert compared >= 6


def buffer_circles(cam: Camera, states: np.ndarray, t: int, q: int, r: float) -> np.ndarray:
    """(q, 1, 3) the circles of one sphere of radius r (m) in buffer frames t+1 .. t+q of its states."""
    px = cam.project(states[t + 1:t + q + 1, 0:3])[:, None]
    return np.concatenate([px, np.full((q, 1, 1), float(cam.sphere_radius_px(r, r)))], axis=-1)


def sliding_sphere(params, v0, frames: int, x0=0.0, spin=None, friction=0, y0=0.0, vy=0.0):
    """One sphere of the world's middle radius launched at (v0, vy) from (x0, y0) with the world's rolling friction
    of index `friction`: its states (frames + 1, 13), its ball."""
    w = params["world"]
    ball = Ball(label=0, color=(0.5, 0.5, 0.5), radius=float(w["radii"][1]), mass=float(w["masses"][1]),
                rolling_friction=float(w["rolling_frictions"][friction]), lateral_friction=float(w["lateral_friction"]),
                spinning_friction=float(w["spinning_friction"]), restitution=float(w["restitution"]))
    cam = Camera.from_params(params["camera"], w)
    with World(w, cam, [ball], 30, 0) as world:
        world.reset([[x0, y0, ball.radius]], [[v0, vy, 0.0]], spin)
        states = [world.state()[0]]
        for _ in range(frames):
            world.step_frame()
            states.append(world.state()[0])
    return np.stack(states), ball, cam


@pytest.mark.parametrize("friction", [0, 1])
def test_launch_spin_is_pybullets_sliding_sphere(friction):
    """A sphere launched without spin, of either rolling friction: while it slides its spin is the launch spin of
    its velocity and the time since (to 2% of the rolling spin), far from the rolling spin; once it rolls, the
    two agree. Without the rolling friction's braking the high one's spin is off by up to 0.23 x the rolling spin."""
    params = composed()
    w = params["world"]
    states, ball, _ = sliding_sphere(params, 2.0, 10, x0=-0.4, friction=friction)
    mu_g = float(w["lateral_friction"]) * float(w["gravity"])
    r = np.array([ball.radius])
    braking = ball.rolling_friction * float(w["gravity"]) / r
    sliding = contact_speed(states, np.full(len(states), ball.radius)) > SLIP_SPEED
    assert sliding[1:4].all() and not sliding[-1]  # slides ~0.12 s (0.15 s braked) from 2 m/s, then rolls
    unbraked = []
    for k, s in enumerate(states):
        ours = launch_spin(s[None, 7:10], r, k / 30, mu_g, braking)[0]
        rolling = rolling_spin(s[None, 7:10], r)[0]
        assert np.abs(ours - s[10:13])[:2].max() <= 0.02 * np.abs(rolling).max(), (k, ours, s[10:13])
        if sliding[k] and k > 0:
            assert np.abs(rolling - s[10:13])[:2].max() > 0.1 * np.abs(rolling).max()
        unbraked.append(np.abs(launch_spin(s[None, 7:10], r, k / 30, mu_g)[0] - s[10:13])[:2].max() / np.abs(rolling).max())
    assert max(unbraked) > 0.1 if friction else max(unbraked) <= 0.02


@pytest.mark.parametrize("launch, frames_before", [("rolling", 1), ("rolling", 2), ("still", 1), ("still", 2),
                                                   ("still", 3)])
def test_ours_carries_the_spin_through_a_wall_bounce_in_the_buffer(tmp_path, monkeypatch, launch, frames_before):
    """A sphere bounces off a wall `frames_before` frames before t+q: the wall reverses its velocity, not its spin
    (its friction brakes the spin and lifts the sphere). Rolling at 1.5 m/s long after its launch, or launched at
    3 m/s without spin as the generator launches (sliding still when it hits). Ours replays that frame (1), or
    fits the velocity before it that lands on the frames after (2), or, where every buffer frame is after the
    bounce (3: no collision in the buffer), fits its state before the bounce (`fit_bounces`, without which ours
    is as far off as the thesis's): its velocity within 5% and its spin within 10% of the truth at t+q, where the
    rolling spin of the new velocity is off by more than the spin itself (the thesis's). Not covered, though within
    BOUNCE_FRAMES (4, where the val split's errors are lowest): the rolling sphere 3 frames after (its hop ends
    in the buffer and the fit lands from another hop: spin off by 8.2 rad/s for 5.7) or 4 after (off by 8.6 for
    6.2), and the still one 4 frames after (off by 18.0 for 5.0 rad/s)."""
    params = composed()
    r = float(params["world"]["radii"][1])
    v0, x0, spin = (1.5, 0.2, [[0.0, 1.5 / r, 0.0]]) if launch == "rolling" else (3.0, 0.0, None)
    states, ball, cam = sliding_sphere(params, v0, 10, x0=x0, spin=spin)
    bounce = int(np.argmax(np.diff(states[:, 7]) < -v0 / 2))  # the frame before the one the sphere bounced in
    q = 3
    t = bounce - q + frames_before  # buffer frames t+1 .. t+q; the bounce after frame t+q-frames_before
    first = 40 if launch == "rolling" else t + 1  # frames since the launch at t+1
    truth = states[t + q]
    circles = buffer_circles(cam, states, t, q, r)
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")
    seen = truth[None, 7:10]

    def spin_error(estimator):
        d = Deanimator(model, meta, params, cam, 30, "farneback", estimator)
        velocity, spins, _ = d.motion(circles, [ball], seen.copy(), first)
        if estimator == "ours":
            assert np.abs(velocity[0, :2] - truth[7:9]).max() < 0.05 * v0, (velocity, truth[7:10])
        return np.abs(spins[0, :2] - truth[10:12]).max()

    size = np.abs(truth[10:12]).max()
    assert spin_error("ours") < 0.1 * size, truth[10:13]
    assert spin_error("thesis") > size, truth[10:13]
    if frames_before == 3:
        monkeypatch.setattr("pipeline.deanimate.BOUNCE_FRAMES", 0)
        assert spin_error("ours") > size, truth[10:13]


@pytest.mark.parametrize("wz", [-20.0, -12.0, 0.0, 8.0, 20.0])
def test_ours_fits_the_spin_about_the_vertical_before_a_bounce_in_the_last_frame(tmp_path, monkeypatch, wz):
    """A sphere rolling at an angle into a wall with a spin about the vertical (which an earlier bounce leaves and
    no frame shows) bounces in the buffer's last frame: the wall's friction turns that spin into velocity along
    the wall. With `BOUNCE_SPIN` fitted, ours' velocity along the wall at t+q is PyBullet's to 0.005 m/s and its
    spin about the vertical to 0.05 rad/s; the launch's (none) is off by more than 0.1 m/s wherever wz is not 0.
    At 20 rad/s (18.7 at the wall) the replay with the launch's spin lands the sphere more than REPLAY_AGREEMENT
    off along the wall, so it is not carried and "fitted" changes nothing (its velocity at least 10 times as far
    off: 0.80 and 0.06 m/s); "before", which fits the spin before that check, is as close as "fitted" is below."""
    params = composed()
    r = float(params["world"]["radii"][1])
    states, ball, cam = sliding_sphere(params, 1.2, 12, x0=0.1, y0=-0.1, vy=0.6, spin=[[-0.6 / r, 1.2 / r, wz]])
    q = 3
    t = int(np.argmax(np.diff(states[:, 7]) < -0.5)) - q + 1  # the +x wall in the frame before t+q
    truth = states[t + q]
    circles = buffer_circles(cam, states, t, q, r)
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")
    errors = {}
    for choice in ("fitted", "before", "none"):
        monkeypatch.setattr("pipeline.deanimate.BOUNCE_SPIN", choice)
        velocity, spins, _ = Deanimator(model, meta, params, cam, 30, "farneback", "ours").motion(
            circles, [ball], np.zeros((1, 3)), 40)  # the buffer's velocity: the replay's alone
        errors[choice] = abs(velocity[0, 1] - truth[8]), abs(spins[0, 2] - truth[12])
    assert errors["before"][0] < 0.005 and errors["before"][1] < 0.05, errors
    if abs(wz) > 15:
        assert errors["fitted"][0] > 10 * errors["before"][0], errors
        return
    assert errors["fitted"] == errors["before"], errors
    assert errors["none"][0] > 0.1 if wz else errors["none"] == errors["fitted"], errors


@pytest.mark.parametrize("launch, frames_before", [("still", 1), ("still", 2), ("rolling", 1), ("rolling", 2)])
def test_ours_keeps_the_height_of_a_hop_the_replay_carries(tmp_path, monkeypatch, launch, frames_before):
    """A sphere bounces off a wall `frames_before` frames before t+q (as in the test of the spin through a wall
    bounce) and the wall's friction lifts it 4-16 mm off the floor: the replay through the bounce carries that hop.
    With `REPLAY_HEIGHT` "replay" ours' centre at t+q is at PyBullet's height to 0.5 mm and its rollout two frames
    on lands within 0.2 px of PyBullet's; "ground" puts it on the floor with the replay's vertical velocity, and
    two frames on it is at least 0.1 px further off (0.29-2.08 px here)."""
    params = composed()
    r = float(params["world"]["radii"][1])
    v0, x0, spin = (1.5, 0.2, [[0.0, 1.5 / r, 0.0]]) if launch == "rolling" else (3.0, 0.0, None)
    states, ball, cam = sliding_sphere(params, v0, 12, x0=x0, spin=spin)
    bounce = int(np.argmax(np.diff(states[:, 7]) < -v0 / 2))
    q = 3
    t = bounce - q + frames_before
    first = 40 if launch == "rolling" else t + 1
    truth = states[t + q]
    assert truth[2] - r > 0.004  # in the air at t+q
    circles = buffer_circles(cam, states, t, q, r)
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")
    errors = {}
    for choice in ("replay", "ground"):
        monkeypatch.setattr("pipeline.deanimate.REPLAY_HEIGHT", choice)
        d = Deanimator(model, meta, params, cam, 30, "farneback", "ours")
        velocity, spins, heights = d.motion(circles, [ball], truth[None, 7:10].copy(), first)
        rolled, _ = d.rollout([ball], cam.backproject(circles[-1, :, :2], heights), velocity, spins, 2)
        errors[choice] = abs(heights[0] - truth[2]), np.abs(cam.project(rolled[2, 0, 0:3])
                                                            - cam.project(states[t + q + 2, 0:3])).sum()
    assert errors["replay"][0] < 5e-4 and errors["replay"][1] < 0.2, errors
    assert errors["ground"][0] == pytest.approx(truth[2] - r), errors
    assert errors["ground"][1] > errors["replay"][1] + 0.1, errors


@pytest.mark.parametrize("off", [[0.2, 0.0], [-0.2, 0.1], [0.0, 0.2]])
def test_the_replay_through_a_collision_in_the_last_frame_fits_its_start_to_the_centre_seen(tmp_path, monkeypatch, off):
    """A rolling sphere strikes one at rest between the buffer's last two frames; the first centre is `off` (px),
    as the centres' noise puts it, so the velocity the replay starts from is off too. With `REPLAY_FIT` fitted,
    the start that lands both spheres on the centres seen at t+q leaves ours' velocities at t+q at most 0.75 of
    the unfitted replay's error from PyBullet's (0.51-0.68 here), and both replays carry the collision."""
    params = composed()
    w = params["world"]
    r = float(w["radii"][1])
    balls = [Ball(label=0, color=(0.5, 0.5, 0.5), radius=r, mass=float(w["masses"][1]),
                  rolling_friction=float(w["rolling_frictions"][0]), lateral_friction=float(w["lateral_friction"]),
                  spinning_friction=float(w["spinning_friction"]), restitution=float(w["restitution"]))] * 2
    cam = Camera.from_params(params["camera"], w)
    v0 = 1.5
    with World(w, cam, balls, 30, 0) as world:
        world.reset([[-0.2, 0.0, r], [2 * r, 0.05, r]], [[v0, 0.0, 0.0], [0.0, 0.0, 0.0]],
                    [[0.0, v0 / r, 0.0], [0.0, 0.0, 0.0]])
        states = [world.state()]
        for _ in range(8):
            world.step_frame()
            states.append(world.state())
    states = np.stack(states)
    q = 3
    t = int(np.argmax(np.abs(np.diff(states[:, 1, 7])) > 0.1)) - q + 1  # the collision in the frame before t+q
    truth = states[t + q]
    circles = np.concatenate([buffer_circles(cam, states[:, k], t, q, r) for k in range(2)], axis=1)
    circles[0, 0, :2] += off
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")
    errors = {}
    for choice in ("fitted", "none"):
        monkeypatch.setattr("pipeline.deanimate.REPLAY_FIT", choice)
        d = Deanimator(model, meta, params, cam, 30, "farneback", "ours")
        d.replay.radii_px = circles[-1, :, 2]
        velocity, _, _ = d.motion(circles, balls, np.zeros((2, 3)), None)  # the buffer's velocity: the replay's alone
        errors[choice] = np.abs(velocity[:, :2] - truth[:, 7:9]).max()
    assert errors["none"] < 0.05 and errors["fitted"] < 0.75 * errors["none"], errors


@pytest.mark.parametrize("radius, x0", [(0, 0.21), (1, 0.24), (2, 0.22)])
def test_a_collision_the_replay_does_not_carry_is_also_fitted_as_a_bounce(tmp_path, monkeypatch, radius, x0):
    """A sphere of each radius rolling at 2 m/s bounces off a wall between the first two buffer frames: the
    replay of the last frame does not carry it, and `fit_through`'s fit lands on the centres with a spin 26-57
    rad/s off (4.3-4.4 times the spin itself). `fit_bounces` fits the same centres as a bounce off the wall
    and lands nearer: with WALL_OR_COLLISION "nearer" ours' spin is within 10% of the spin and its velocity
    within 5%. (A scan of 3 radii x 3 speeds x 6 starts x bounces 2-4 frames before t+q, ours' velocity from the
    buffer as evaluate computes it: "nearer" changed the state at t+q by more than 1% or 0.1 rad/s in 8 of 162,
    better in 6 of them, these three among them.)"""
    params = composed()
    w = params["world"]
    r, v0 = float(w["radii"][radius]), 2.0
    ball = Ball(label=0, color=(0.5, 0.5, 0.5), radius=r, mass=float(w["masses"][radius]),
                rolling_friction=float(w["rolling_frictions"][0]), lateral_friction=float(w["lateral_friction"]),
                spinning_friction=float(w["spinning_friction"]), restitution=float(w["restitution"]))
    cam = Camera.from_params(params["camera"], w)
    with World(w, cam, [ball], 30, 0) as world:
        world.reset([[x0, 0.0, r]], [[v0, 0.0, 0.0]], [[0.0, v0 / r, 0.0]])
        states = [world.state()[0]]
        for _ in range(10):
            world.step_frame()
            states.append(world.state()[0])
    states = np.stack(states)
    q = 3
    t = int(np.argmax(np.diff(states[:, 7]) < -v0 / 2)) - q + 2  # the bounce between frames t+1 and t+2
    truth = states[t + q]
    circles = buffer_circles(cam, states, t, q, r)
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")
    size = np.abs(truth[10:12]).max()

    def errors():
        d = Deanimator(model, meta, params, cam, 30, "farneback", "ours")
        d.replay.radii_px = circles[-1, :, 2]
        seen = cam.velocity_to_world(circles[-1, :, :2], our_velocity(circles[..., :2], d.replay), np.array([r]), 30)
        assert seen[0, 0] < 0  # the buffer shows the sphere leaving the wall
        velocity, spins, _ = d.motion(circles, [ball], seen, 40)
        return np.abs(velocity[0, :2] - truth[7:9]).max() / v0, np.abs(spins[0, :2] - truth[10:12]).max()

    velocity, spin = errors()
    assert velocity < 0.05 and spin < 0.1 * size, (velocity, spin, truth[7:13])
    monkeypatch.setattr("pipeline.deanimate.WALL_OR_COLLISION", "collision")
    assert errors()[1] > 3 * size


def middle_sphere(params: dict) -> tuple[Ball, Camera]:
    """A sphere of the world's middle radius and mass, the lower rolling friction, and the camera."""
    w = params["world"]
    ball = Ball(label=0, color=(0.5, 0.5, 0.5), radius=float(w["radii"][1]), mass=float(w["masses"][1]),
                rolling_friction=float(w["rolling_frictions"][0]), lateral_friction=float(w["lateral_friction"]),
                spinning_friction=float(w["spinning_friction"]), restitution=float(w["restitution"]))
    return ball, Camera.from_params(params["camera"], w)


def played(params: dict, cam: Camera, ball: Ball, x: float, v: np.ndarray, spin: np.ndarray, frames: int):
    """The sphere's states (frames + 1, 13) played in PyBullet at 30 fps from (x, -0.3) on the floor."""
    with World(params["world"], cam, [ball], 30, 0) as world:
        world.reset([[x, -0.3, ball.radius]], [v], spin)
        states = [world.state()[0]]
        for _ in range(frames):
            world.step_frame()
            states.append(world.state()[0])
    return np.stack(states)


def vertical_spin_read(tmp_path, params: dict, cam: Camera, ball: Ball, states: np.ndarray, t: int, first: int, q=3):
    """The sphere's true state at t+q, and a call giving ours' spin about the vertical there (`Deanimator.motion`
    on the true buffer circles and velocity, `first` frames after the launch) under the module constants then."""
    truth, r = states[t + q], ball.radius
    circles = buffer_circles(cam, states, t, q, r)
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")

    def read() -> float:
        d = Deanimator(model, meta, params, cam, 30, "farneback", "ours")
        return d.motion(circles, [ball], truth[None, 7:10].copy(), first)[1][0, 2]
    return truth, read


@pytest.mark.parametrize("speed, angle, since", [(1.5, 45, 6), (1.0, 30, 10), (2.0, 60, 6)])
def test_ours_reads_the_spin_about_the_vertical_that_an_earlier_wall_left(tmp_path, monkeypatch, speed, angle, since):
    """A sphere rolling into a wall at `angle` to it bounced `since` frames before t+q (more than BOUNCE_FRAMES, so
    no fit lands on the bounce): the wall's friction spun it about the vertical, by more than 0.3 x its rolling
    spin, which no frame shows. Ours (`wall_spins`) plays the bounce from the velocity before it that restitution
    says, rescaled (WALL_ITERATIONS, 1) to the velocity seen: within 5% of PyBullet's spin (0.8-3.4% measured);
    not rescaled (0) it is 24-37% off, and without it (WALL_SPIN "none") the spin is zero."""
    params = composed()
    half = float(params["world"]["box_size"]) / 2
    v = speed * np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle)), 0.0])
    ball, cam = middle_sphere(params)
    r = ball.radius
    states = played(params, cam, ball, half - 0.35, v, rolling_spin(v[None], r), 30)
    bounce = int(np.argmax(np.diff(states[:, 7]) < -0.3 * speed))  # the frame before the one it bounced in
    truth, spin_about_vertical = vertical_spin_read(tmp_path, params, cam, ball, states, bounce + since - 3, 40)
    z = truth[12]
    assert abs(z) > 0.3 * np.abs(rolling_spin(truth[None, 7:10], r)).max()
    assert abs(spin_about_vertical() - z) < 0.05 * abs(z), (spin_about_vertical(), z)
    monkeypatch.setattr("pipeline.deanimate.WALL_ITERATIONS", 0)
    assert abs(spin_about_vertical() - z) > 0.2 * abs(z)
    monkeypatch.setattr("pipeline.deanimate.WALL_SPIN", "none")
    assert spin_about_vertical() == 0.0


@pytest.mark.parametrize("speed, angle, gap, t", [(1.5, 45, 0.05, 4), (2.0, 30, 0.06, 4), (2.0, 45, 0.08, 3)])
def test_ours_plays_a_bounce_right_after_the_launch_from_the_launch(tmp_path, monkeypatch, speed, angle, gap, t):
    """A sphere launched without spin `gap` m from a wall and heading for it bounces off it between frames 1 and
    2, more than BOUNCE_FRAMES frames before t+q, but too soon after the launch for a play from ceil(tau) + 1
    frames back. With EARLY_BOUNCE "launch" ours plays it from the launch: the spin about the vertical that the
    wall left is within 12% of PyBullet's (2-10% measured); "skip" leaves it at zero."""
    params = composed()
    half = float(params["world"]["box_size"]) / 2
    v = speed * np.array([np.cos(np.radians(angle)), np.sin(np.radians(angle)), 0.0])
    ball, cam = middle_sphere(params)
    states = played(params, cam, ball, half - ball.radius - gap, v, np.zeros((1, 3)), t + 3)
    assert int(np.argmax(np.diff(states[:, 7]) < -0.3 * speed)) == 1  # it bounced between frames 1 and 2
    truth, spin_about_vertical = vertical_spin_read(tmp_path, params, cam, ball, states, t, t + 1)
    z = truth[12]
    assert abs(z) > 5.0
    monkeypatch.setattr("pipeline.deanimate.EARLY_BOUNCE", "launch")
    assert abs(spin_about_vertical() - z) < 0.12 * abs(z), (spin_about_vertical(), z)
    monkeypatch.setattr("pipeline.deanimate.EARLY_BOUNCE", "skip")
    assert spin_about_vertical() == 0.0


@pytest.mark.parametrize("friction", [0, 1])
def test_launch_speed_is_pybullets_through_the_change_to_rolling(friction):
    """A sphere launched without spin, frame by frame: the speed at the last of three centres that `launch_speed`
    gives for its own rolling friction is PyBullet's to 0.1 px/frame (while it slides, its frames' displacements
    lag its speed by a substep's half of the deceleration, 0.09), and it says which frames it slid in and rolled
    at; where it starts rolling between the centres, the launch's is nearer than the slope of the quadratic through
    them, which is off by up to more than 0.3."""
    params = composed()
    states, ball, cam = sliding_sphere(params, 2.0, 10, x0=-0.4, friction=friction)
    px = cam.project(states[:, 0:3])
    speeds = np.linalg.norm(cam.velocity_to_pixels(states[:, 0:3], states[:, 7:10], 30), axis=1)
    replay = Replay(cam, params["world"], 30, [float(c) for c in params["world"]["rolling_frictions"]])
    decel = replay.rolling_decelerations(np.array([float(cam.sphere_radius_px(ball.radius, ball.radius))]))
    rolls = contact_speed(states, np.full(len(states), ball.radius)) < 1e-3  # the contact point at rest
    quadratic = []  # its error where the sphere starts rolling between the centres
    for e in range(2, len(px)):
        m = buffer_motion(px[e - 2:e + 1, None])
        speed, slid, rolled = (x[0, friction] for x in launch_speed(m.speed, float(e), replay.sliding, decel))
        assert abs(speed - speeds[e]) < 0.1 and slid == (not rolls[e - 2]) and rolled == rolls[e]
        if slid and rolled:  # the quadratic's slope at the last centre: the central difference plus the second
            quadratic.append(abs(np.linalg.norm(m.central[0] + m.second[0]) - speeds[e]))
            assert abs(speed - speeds[e]) < quadratic[-1]
    assert max(quadratic) > 0.3


@pytest.mark.parametrize("friction", [0, 1])
def test_launch_deceleration_is_pybullets_sliding_sphere(friction):
    """A sphere launched without spin slides, then rolls: the second difference of its last three centres that
    `launch_deceleration` gives for its own rolling friction is PyBullet's, frame by frame through the change
    from sliding (1.4 px/frame^2) to rolling (to 0.05 px/frame^2: PyBullet's steps inside a frame place the
    change to 1/8 frame); the other friction's is off by more than 1 in the frames of the change (it rolls
    sooner or later). That is what the evidence reads: at the frame where they part most, the motion's
    likelihood favours the true friction by more than 5:1 with the launch known (`friction_likelihood(launched=)`),
    by less than 2:1 without it."""
    params = composed()
    w = params["world"]
    states, ball, cam = sliding_sphere(params, 2.0, 10, x0=-0.4, friction=friction)
    px = cam.project(states[:, 0:3])
    replay = Replay(cam, w, 30, [float(c) for c in w["rolling_frictions"]])
    radius_px = float(cam.sphere_radius_px(ball.radius, ball.radius))
    decel = replay.rolling_decelerations(np.array([radius_px]))  # (1, K)
    seen, ours, other = [], [], []
    for e in range(2, len(px)):
        c1, c2, c3 = px[e - 2], px[e - 1], px[e]
        along = (c2 - c1) / np.linalg.norm(c2 - c1)
        seen.append(-(c3 - 2 * c2 + c1) @ along)
        expected = launch_deceleration(np.array([np.linalg.norm(c3 - c1) / 2]), float(e), replay.sliding, decel)
        ours.append(expected[0, friction])
        other.append(expected[0, 1 - friction])
    seen, ours, other = map(np.array, (seen, ours, other))
    assert seen.max() > 1.3 and seen.min() < 0.3  # slides, then rolls
    np.testing.assert_allclose(ours, seen, atol=0.05)
    assert np.abs(other - seen).max() > 1.0
    e = 2 + int(np.abs(other - seen).argmax())  # the evidence at that frame: the launch tells the frictions apart
    circles = np.concatenate([px[e - 2:e + 1, None], np.full((3, 1, 1), radius_px)], axis=-1)
    launched, unknown = friction_likelihood(circles, replay, float(e))[0], friction_likelihood(circles, replay)[0]
    assert launched[friction] / launched[1 - friction] > 5 and unknown.max() / unknown.min() < 2


def test_the_replay_starts_from_the_velocity_at_the_frame_before(tmp_path, monkeypatch):
    """A sphere launched without spin at 3 m/s slides into a wall in the buffer's last frame: ours replays that
    frame from t+q-1, at the velocity there, which is the mean over the frame before less half a frame of
    sliding (`REPLAY_START` "decelerated"; the velocity at t+q within 0.5% of the truth); the mean alone lands 2%
    off."""
    params = composed()
    r = float(params["world"]["radii"][1])
    states, ball, cam = sliding_sphere(params, 3.0, 10)
    bounce = int(np.argmax(np.diff(states[:, 7]) < -1.5))
    q, t = 3, bounce - 2
    circles = buffer_circles(cam, states, t, q, r)
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")
    error = {}
    for start in ("decelerated", "mean"):
        monkeypatch.setattr("pipeline.deanimate.REPLAY_START", start)
        d = Deanimator(model, meta, params, cam, 30, "farneback", "ours")
        velocity, _, _ = d.motion(circles, [ball], states[t + q][None, 7:10].copy(), t + 1)
        error[start] = np.abs(velocity[0, :2] - states[t + q, 7:9]).max() / 3.0
    assert error["decelerated"] < 0.005 and error["mean"] > 0.015, error


def test_the_true_label_reference_rolls_the_estimators_state_on_with_the_true_labels(sims, tmp_path, monkeypatch):
    """`estimate_true_labels` starts from the estimator's own state with each matched sphere's true label: where
    ours has every label right (mass: the size tells) it is ours' own rollout, not run again; where the labels
    are wrong (forced here: each one label up), it is that state rolled on with the true masses (in this window
    two spheres meet in the horizon: 35.7 and 11.7 px at step 20 with the wrong masses, 25.3 and 4.2 with the true)."""
    params, runs = sims
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")
    write_simulation(tmp_path / "sim", *runs[1])
    sim = load_simulation(tmp_path / "sim")
    frames, t, last = dict(enumerate(sim.frames)), 20, 23
    d = Deanimator(model, meta, params, sim.camera, sim.fps, "farneback", "ours")
    right = {"ours": Score(20)}
    score_window(right, {"ours": d}, sim, frames, t, 3, 20)
    assert right["ours"].label_hits and all(right["ours"].label_hits)
    assert right["ours"].refs["estimate_true_labels"].pos == right["ours"].errors.pos

    label = d.label

    def one_up(*args, **kwargs):
        labels, probs, told = label(*args, **kwargs)
        return (labels + 1) % 3, probs, told

    monkeypatch.setattr(d, "label", one_up)
    wrong = {"ours": Score(20)}
    score_window(wrong, {"ours": d}, sim, frames, t, 3, 20)
    assert wrong["ours"].label_hits and not any(wrong["ours"].label_hits)
    pred = d.predict([frames[t + 1 + i] for i in range(3)], 20, first=t + 1)
    k = [int(np.argmin(np.abs(pred.circles[-1, :, :2] - c).sum(1))) for c in sim.positions_px()[:, last]]
    balls = list(pred.balls)
    for i, j in enumerate(k):
        balls[j] = d.relabel(balls[j], sim.balls[i].label)
    start = pred.states[0]
    expected = StepErrors(20)
    expected.add(sim.camera, sim.fps, d.rollout(balls, start[:, 0:3], start[:, 7:10], start[:, 10:13], 20)[0][:, k],
                 sim.positions_px()[:, last:last + 21], sim.velocities_px()[:, last:last + 21],
                 {c: np.zeros(len(k)) for c in CONDITIONS})
    got = wrong["ours"].refs["estimate_true_labels"]
    assert all(sorted(got.pos[w]) == sorted(expected.pos[w]) for w in range(1, 21))
    assert sum(got.pos[20]) < sum(wrong["ours"].errors.pos[20]) - 10


def test_the_true_spin_references_replace_only_the_estimators_spin(sims, tmp_path):
    """`estimate_true_spin` starts from the estimator's state with the matched spheres' true spin: scored on the same
    spheres as the estimator. Launched without spin, every sphere slides for its first frames, so the thesis's
    rolling spin is wrong there and the true one brings its predictions nearer (at step 5, summed over windows:
    27.6 -> 13.9 px here); before any collision the spin about the vertical axis is nil, so the horizontal spin
    alone does as well."""
    params, runs = sims
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")
    write_simulation(tmp_path / "sim", *runs[1])
    sim = load_simulation(tmp_path / "sim")
    d = Deanimator(model, meta, params, sim.camera, sim.fps, "farneback", "thesis")
    score = {"thesis": Score(20)}
    for t in (0, 1, 2):
        score_window(score, {"thesis": d}, sim, dict(enumerate(sim.frames)), t, 3, 20)
    s = score["thesis"]
    own, spun, flat = (np.sum(e.pos[5]) for e in (s.errors, s.refs["estimate_true_spin"],
                                                   s.refs["estimate_true_horizontal_spin"]))
    assert set(TRUE_SPINS) <= set(s.refs) and len(s.refs["estimate_true_spin"].pos[5]) == len(s.errors.pos[5]) == 9
    assert spun < 0.6 * own and flat < 0.6 * own, (own, spun, flat)


def test_the_estimators_are_compared_on_the_true_spheres_both_matched(sims, tmp_path):
    """`Score.common` holds each estimator's errors and label hits on the true spheres that every estimator matched:
    where the thesis's misses one (forced here: its first match dropped), ours' common errors are its own without
    that sphere's, and the thesis's are its own."""
    params, runs = sims
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")
    write_simulation(tmp_path / "sim", *runs[1])
    sim = load_simulation(tmp_path / "sim")
    dean = {e: Deanimator(model, meta, params, sim.camera, sim.fps, "farneback", e) for e in ("ours", "thesis")}
    scores, seen = {e: Score(20) for e in dean}, {}
    for name, score in scores.items():
        def add(truth, circles, tally=score.tally, name=name):
            pairs = type(tally).add(tally, truth, circles)
            seen[name] = pairs[1:] if name == "thesis" else pairs
            return seen[name]
        score.tally.add = add
    score_window(scores, dean, sim, dict(enumerate(sim.frames)), 20, 3, 20)
    missed = {p[0] for p in seen["ours"]} - {p[0] for p in seen["thesis"]}
    assert len(missed) == 1 and len(seen["ours"]) == 3
    ours, thesis = scores["ours"], scores["thesis"]
    kept = [i for i, p in enumerate(seen["ours"]) if p[0] not in missed]
    for w in (1, 20):
        assert ours.common.pos[w] == [ours.errors.pos[w][i] for i in kept]
        assert ours.common.vel[w] == [ours.errors.vel[w][i] for i in kept]
        assert thesis.common.pos[w] == thesis.errors.pos[w] and thesis.common.vel[w] == thesis.errors.vel[w]
    assert ours.common_label_hits == [ours.label_hits[i] for i in kept] and len(thesis.common_label_hits) == 2
    assert ours.common_cnn_hits == [ours.cnn_hits[i] for i in kept]
    assert ours.common.tags["collision_horizon"] == [ours.errors.tags["collision_horizon"][i] for i in kept]
    assert len(ours.errors.window_pos[20]) == len(ours.common.window_pos[20]) == 1
    # ours says per matched sphere whether its motion tells the frictions apart: never in mass (one friction)
    assert ours.told == [False] * len(ours.label_hits) and len(ours.told) == 3 and thesis.told == []


def test_with_the_launch_unknown_ours_reads_no_frame_index(sims, tmp_path):
    """`evaluate.launch: unknown`: ours predicts from the buffer alone, as where `first` is not given; known, it reads
    the frames since the launch without spin: in the window right after it the spheres still slide, and its spin at
    t+q is not the rolling one."""
    params, runs = sims
    model, meta = load_checkpoint(checkpoint(tmp_path), "mass", "buffer_flow")
    write_simulation(tmp_path / "sim", *runs[1])
    sim = load_simulation(tmp_path / "sim")
    unknown = {**params, "evaluate": {**params["evaluate"], "launch": "unknown"}}
    buffer = sim.frames[1:4]
    known, blind = (Deanimator(model, meta, p, sim.camera, sim.fps, "farneback", "ours") for p in (params, unknown))
    told, untold, none = known.predict(buffer, 20, first=1), blind.predict(buffer, 20, first=1), known.predict(buffer, 20)
    assert np.array_equal(untold.states, none.states) and np.array_equal(untold.labels, none.labels)
    assert not np.allclose(told.states[0, :, 10:12], untold.states[0, :, 10:12])
