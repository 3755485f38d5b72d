"""Proposals: backtracking, colour, the velocity estimators, empty windows."""

import numpy as np

from pipeline.motion import our_velocity
from pipeline.proposals import mean_colour, sample_bilinear, window_proposals
from stages.proposals import PROPOSAL_COLUMNS, proposal_rows


def test_bilinear_sampling_is_exact_on_a_linear_field():
    ys, xs = np.mgrid[:20, :30].astype(float)
    field = np.stack([2 * xs + 1, -ys], axis=-1)
    pts = np.array([[3.25, 4.5], [10.0, 0.0], [28.9, 18.1]])
    np.testing.assert_allclose(sample_bilinear(field, pts), np.column_stack([2 * pts[:, 0] + 1, -pts[:, 1]]))


def test_our_velocity_regimes():
    t = np.arange(3.0)[:, None, None]
    v, a = np.array([[2.0, -1.0]]), np.array([[-0.8, 0.4]])
    constant = 10 + v * t
    np.testing.assert_allclose(our_velocity(constant)[0], v[0])
    decelerating = 10 + v * t + 0.5 * a * t**2  # sliding: the quadratic's slope at the last frame
    np.testing.assert_allclose(our_velocity(decelerating)[0], v[0] + 2 * a[0])
    bounce = np.array([[[0.0, 0.0]], [[5.0, 0.0]], [[0.0, 0.0]]])  # reversed by a collision
    np.testing.assert_allclose(our_velocity(bounce)[0], [-5.0, 0.0])


def test_our_velocity_picks_the_rolling_deceleration_that_acts():
    from pipeline.camera import Camera
    from pipeline.config import load_params
    from pipeline.motion import Replay

    params = load_params("params.yaml")
    camera = Camera.from_params(params["camera"], params["world"])
    replay = Replay(camera, params["world"], 30)
    replay.radii_px = camera.sphere_radius_px(np.array([0.04, 0.09]), np.array([0.04, 0.09]))
    decel = replay.rolling_decelerations()  # (2 spheres, 2 rolling frictions), px / frame^2
    # (5/7) c g / r at 256 px/m and 30 fps: 0.01 rolling friction, r = 0.04 m -> 0.50 px/frame^2
    np.testing.assert_allclose(decel[0, 1], 5 / 7 * 0.01 * 9.81 / 0.04 * camera.pixels_per_metre / 900, rtol=1e-3)
    direction = np.array([[0.6, 0.8], [-1.0, 0.0]])
    t = np.arange(3.0)[:, None, None]
    for k in range(2):
        a = decel[:, k][:, None] * direction
        v0 = 6.0 * direction
        centres = 50 + v0 * t - 0.5 * a * t**2 + np.array([[0.03, -0.02], [-0.01, 0.02]]) * (t == 1)  # noise
        want = v0 - a * 2  # the velocity at the last frame
        np.testing.assert_allclose(our_velocity(centres, replay), want, atol=0.05)


def test_mean_colour_inside_the_circle():
    img = np.full((40, 40, 3), 255, np.uint8)
    yy, xx = np.mgrid[:40, :40]
    img[(xx - 20) ** 2 + (yy - 15) ** 2 <= 36] = [51, 102, 204]
    np.testing.assert_allclose(mean_colour(img, np.array([[20.0, 15.0, 6.0]]))[0], [0.2, 0.4, 0.8])


def test_a_window_without_spheres_yields_no_rows():
    frames = {i: np.full((64, 64, 3), 255, np.uint8) for i in range(1, 4)}
    backward = {a: np.zeros((64, 64, 2), np.float32) for a in (1, 2)}
    for detector in ("ours", "thesis"):
        circles, colours, v_ours, v_flow = window_proposals(frames, backward, 0, 3, detector)
        assert circles.shape == (3, 0, 3)
        rows = proposal_rows(0, 0, 3, detector, circles, colours, v_ours, v_flow, np.zeros((3, 1, 3)))
        assert set(rows) == set(PROPOSAL_COLUMNS) and all(len(v) == 0 for v in rows.values())


def test_backtracking_with_true_flow_recovers_the_centres():
    """A disc moving 4 px right a frame; the backward flow holds the true motion on the disc."""
    size, r = 96, 10.0
    centres = [30.0, 34.0, 38.0]
    yy, xx = np.mgrid[:size, :size]
    frames, backward = {}, {}
    for i, cx in enumerate(centres, start=1):
        img = np.full((size, size, 3), 255, np.uint8)
        img[(xx - cx) ** 2 + (yy - 48) ** 2 <= r * r] = [180, 60, 50]
        frames[i] = img
    for a in (1, 2):
        flow = np.zeros((size, size, 2), np.float32)
        flow[(xx - centres[a]) ** 2 + (yy - 48) ** 2 <= r * r] = [-4.0, 0.0]
        backward[a] = flow
    for detector in ("ours", "thesis"):
        circles, colours, v_ours, v_flow = window_proposals(frames, backward, 0, 3, detector)
        assert circles.shape[1] == 1
        np.testing.assert_allclose(circles[:, 0, 0], centres, atol=0.5)
        np.testing.assert_allclose(v_flow[0], [4.0, 0.0], atol=1e-6)
        np.testing.assert_allclose(v_ours[0], [4.0, 0.0], atol=0.2)
        # The thesis's blob radius runs ~0.4 px large, so its mean colour takes in some white.
        np.testing.assert_allclose(colours[0], np.array([180, 60, 50]) / 255, atol=0.02 if detector == "ours" else 0.1)
    rows = proposal_rows(7, 0, 3, "ours", circles, colours, v_ours, v_flow,
                         np.array([[[c, 48.0, r]] for c in centres]))
    assert list(rows["frame"]) == [1, 2, 3] and list(rows["gt_ball"]) == [0, 0, 0] and min(rows["iou"]) > 0.8


def test_the_buffer_fit_of_a_rolling_centre():
    """A line through every frame once the rolling deceleration is added back: nearer the truth than the
    last noisy centre; a sphere that slides or collides keeps its last centre."""
    from pipeline.camera import Camera
    from pipeline.config import load_params
    from pipeline.motion import Replay, fitted_centre

    params = load_params("params.yaml")
    camera = Camera.from_params(params["camera"], params["world"])
    replay = Replay(camera, params["world"], 30)
    q, r_px = 8, np.full(3, float(camera.sphere_radius_px(0.07)))
    a = replay.rolling_decelerations(r_px)[0, 1]  # the higher rolling friction's, px/frame^2
    t = np.arange(q, dtype=float)[:, None]
    along = np.array([0.6, 0.8])
    rolling = 40 + 5 * along * t - 0.5 * a * along * t**2
    sliding = 90 + 5 * along * t - 0.5 * replay.sliding * along * t**2
    bounce = np.where(t < 6, 150 + 4 * t, 150 + 4 * 5 - 4 * (t - 5)) * [1.0, 0.0] + [0.0, 30.0]
    truth = np.stack([rolling, sliding, bounce], axis=1)  # (q, 3, 2)
    noise = np.random.default_rng(0).normal(0, 0.05, truth.shape)
    fit = fitted_centre(truth + noise, r_px, replay)
    assert np.abs(fit[0] - truth[-1, 0]).sum() < 0.5 * np.abs(noise[-1, 0]).sum()
    np.testing.assert_array_equal(fit[1:], (truth + noise)[-1, 1:])
    np.testing.assert_array_equal(fitted_centre(truth[:2], r_px, replay), truth[1])  # q = 2: nothing to fit


def test_the_buffer_fit_takes_the_radius_and_colour_of_every_frame():
    """Our detector's radius and colour averaged over the frames a sphere was seen in (fit=True); t+q's alone
    without it."""
    size = 96
    yy, xx = np.mgrid[:size, :size]
    radii, shades = [9.0, 10.0, 11.0], [(180, 60, 50), (170, 70, 50), (160, 80, 50)]
    frames = {}
    for i, (cx, r, shade) in enumerate(zip([30.0, 34.0, 38.0], radii, shades), start=1):
        img = np.full((size, size, 3), 255, np.uint8)
        img[(xx - cx) ** 2 + (yy - 48) ** 2 <= r * r] = shade
        frames[i] = img
    last, colour_last, _, _ = window_proposals(frames, {}, 0, 3, "ours")
    fitted, colour_fit, _, _ = window_proposals(frames, {}, 0, 3, "ours", fit=True)
    np.testing.assert_allclose(last[:, 0, 2], radii[-1], atol=0.3)
    np.testing.assert_allclose(fitted[:, 0, 2], np.mean(radii), atol=0.3)
    np.testing.assert_allclose(fitted[..., :2], last[..., :2])  # the centres stay as seen
    np.testing.assert_allclose(colour_last[0], np.array(shades[-1]) / 255, atol=0.02)
    np.testing.assert_allclose(colour_fit[0], np.mean(shades, axis=0) / 255, atol=0.02)
