"""What the motion, the size and the colour say about a sphere's label, on hand-made buffers."""

import numpy as np
import pytest

from pipeline.camera import Camera
from pipeline.evidence import APPEARANCE_FLOOR, REST_FLOOR, appearance_likelihood, friction_likelihood
from pipeline.proposals import Replay
from pipeline.scene import label_table
from tests.conftest import composed


@pytest.fixture(scope="module")
def world():
    params = composed()
    camera = Camera.from_params(params["camera"], params["world"])
    return params, camera, Replay(camera, params["world"], 30)  # rolling frictions 0.0001 and 0.01


def buffers(paths, r_px):
    """circles (3, N, 3) from centre paths (3, N, 2) of spheres of one radius."""
    paths = np.asarray(paths, dtype=float)
    return np.concatenate([paths, np.full(paths.shape[:2] + (1,), r_px)], axis=-1)


def test_the_motion_reads_rolling_stopping_rest_and_collision(world):
    _, camera, replay = world
    r_px = float(camera.sphere_radius_px(0.07))
    low, high = replay.rolling_decelerations(np.array([r_px]))[0]  # ~0.003, ~0.285 px/frame^2
    slide = replay.sliding                                          # ~1.4 px/frame^2
    t = np.arange(3.0)[:, None]
    along = np.array([0.6, 0.8])
    circles = buffers(np.stack([
        50 + 5 * along * t - 0.5 * high * along * t**2,     # rolling against the high friction
        50 + 5 * along * t,                                 # rolling freely
        np.full((3, 2), 80.0) + 0 * t,                      # at rest
        [[0.0, 0.0], [6.0, 0.0], [0.0, 0.0]],               # bounced back: a collision
        120 + along * np.array([[0.0], [0.1], [0.1]]),      # stopped inside the buffer (0.1 < high)
        50 + 8 * along * t - 0.5 * 0.7 * along * t**2,      # slipping into rolling (between high and slide)
        50 + 8 * along * t - 0.5 * slide * along * t**2,    # sliding
        50 + 5 * along * t + np.array([[0, 0], [0, 0], [0.6, -0.45]]),  # turned aside: no rolling or sliding line
    ], axis=1), r_px)
    like = friction_likelihood(circles, replay)
    ratio = like[:, 1] / like[:, 0]  # high against low friction
    assert like.shape == (8, 2)
    assert ratio[0] > 20 and ratio[1] < 1 / 20
    assert 10 < ratio[2] <= 1 / REST_FLOOR       # rest: the high friction, no surer than 1 / REST_FLOOR
    np.testing.assert_allclose(ratio[3], 1.0)    # a collision says nothing
    assert ratio[4] > 1                          # stopping is no sign of the low friction's free rolling
    assert 1.1 < ratio[5] < 3                    # a slide into rolling: the high friction's range is shorter
    np.testing.assert_allclose(ratio[6], 1.0, atol=0.2)  # pure sliding: every friction slides alike
    np.testing.assert_allclose(ratio[7], 1.0, atol=1e-6)
    np.testing.assert_array_equal(friction_likelihood(circles[1:], replay), np.ones((8, 2)))  # two frames: nothing


def test_the_size_and_the_colour_pick_the_material(world):
    params, camera, _ = world
    labels = label_table("material", params["world"])  # label 3k + i: radius i, colour 3k + i
    r_px = camera.sphere_radius_px(np.array([row["radius"] for row in labels]))
    shaded = 0.8 * np.array([row["color"] for row in labels])  # a matte sphere under the light
    circles = np.broadcast_to(np.column_stack([np.full((6, 2), 100.0), r_px + 0.1]), (3, 6, 3))
    like = appearance_likelihood(circles, shaded, labels, camera)
    np.testing.assert_array_equal(like.argmax(1), np.arange(6))
    off = like[~np.eye(6, dtype=bool)].reshape(6, 5) / like.diagonal()[:, None]
    assert (off < 1).all() and off.min() >= 0.99 * APPEARANCE_FLOOR**2  # each floored: at most 1 / floor^2
    # Red and olive (labels 0 and 3) share a radius: only the colour tells them apart.
    assert like[0, 0] / like[0, 3] > 50


def test_what_a_setting_fixes_says_nothing(world):
    params, camera, _ = world
    for setting in ("friction", "mass"):
        labels = label_table(setting, params["world"])
        r_px = float(camera.sphere_radius_px(labels[0]["radius"]))
        circles = buffers(np.full((3, 2, 2), 60.0), r_px)
        colours = np.array([0.8 * np.array(labels[0]["color"]), [0.0, 0.0, 0.0]])  # shaded; nothing measured
        like = appearance_likelihood(circles, colours, labels, camera)
        if setting == "friction":  # one radius and one colour: every label alike
            np.testing.assert_allclose(like, like[:, :1].repeat(len(labels), 1))
        else:  # one colour, three radii: the size alone decides
            np.testing.assert_array_equal(like.argmax(1), [0, 0])
            np.testing.assert_allclose(like[1] / like[1, 0], like[0] / like[0, 0])
