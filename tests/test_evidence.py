"""What the motion, the size and the colour say about a sphere's label, on hand-made buffers."""

import numpy as np
import pytest

from pipeline.camera import Camera
from pipeline.evidence import (APPEARANCE_FLOOR, MOTION_FLOOR, REST_FLOOR, TELLS, appearance_likelihood,
                               friction_likelihood, label_evidence, motion_tells)
from pipeline.motion import Replay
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
        120 + along * np.array([[0.0], [0.05], [0.05]]),    # stopped inside the buffer (0.05 < both)
        50 + 8 * along * t - 0.5 * 0.7 * along * t**2,      # slipping into rolling (between high and slide)
        50 + 8 * along * t - 0.5 * slide * along * t**2,    # sliding
        50 + 5 * along * t + np.array([[0, 0], [0, 0], [0.6, -0.45]]),  # turned aside: no rolling or sliding line
        50 + 5 * along * t + np.array([[0, 0], [0, 0], [0.12, 0.16]]),  # sped up by 0.2: noise, or a nudge
    ], axis=1), r_px)
    like = friction_likelihood(circles, replay)
    ratio = like[:, 1] / like[:, 0]  # high against low friction
    rest = (1 - REST_FLOOR) + REST_FLOOR, (1 - REST_FLOOR) * low / high + REST_FLOOR  # high, low
    assert like.shape == (9, 2)
    assert 10 < ratio[0] <= 1 / MOTION_FLOOR and 10 < 1 / ratio[1] <= 1 / MOTION_FLOOR  # clear, and bounded
    np.testing.assert_allclose(ratio[2], rest[0] / rest[1])  # rest: the high friction; the motion is alike
    np.testing.assert_allclose(ratio[3], 1.0)    # a collision says nothing
    # The high friction stops a sphere this slow inside the buffer: its lack of deceleration after the stop
    # is no sign of the low friction's free rolling (read as rolling at a_k, the motion would say low by ~14:1).
    assert rest[0] / rest[1] <= ratio[4] < 1.5 * rest[0] / rest[1]
    assert 1.1 < ratio[5] < 3                    # a slide into rolling: the high friction's range is shorter
    np.testing.assert_allclose(ratio[6], 1.0, atol=0.2)  # pure sliding: every friction slides alike
    np.testing.assert_allclose(ratio[7], 1.0, atol=1e-6)
    assert MOTION_FLOOR <= ratio[8] < 0.1          # nearer the low friction's rolling, no surer than the floor
    np.testing.assert_array_equal(friction_likelihood(circles[1:], replay), np.ones((9, 2)))  # two frames: nothing
    # where the motion tells the frictions apart (what the report splits the labels by): the rolling and the rest,
    # not the collision, the slide or the turn aside, nor a buffer of two frames, nor a world of one friction
    np.testing.assert_array_equal(motion_tells(like), np.maximum(ratio, 1 / ratio) >= TELLS)
    np.testing.assert_array_equal(motion_tells(like)[[0, 1, 2, 3, 6, 7]], [True] * 3 + [False] * 3)
    assert not motion_tells(friction_likelihood(circles[1:], replay)).any()
    one = Replay(camera, {**composed()["world"], "rolling_frictions": [0.01]}, 30)
    assert not motion_tells(friction_likelihood(circles, one)).any()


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
    labels = label_table("friction", params["world"])  # one radius, one colour
    circles = buffers(np.full((3, 1, 2), 60.0), float(camera.sphere_radius_px(labels[0]["radius"])))
    like = appearance_likelihood(circles, 0.8 * np.array([labels[0]["color"]]), labels, camera)
    np.testing.assert_allclose(like, like[:, :1].repeat(len(labels), 1))
    labels = label_table("mass", params["world"])  # one colour, three radii: the size alone decides
    circles = buffers(np.full((3, 1, 2), 60.0), float(camera.sphere_radius_px(labels[2]["radius"])))
    np.testing.assert_array_equal(appearance_likelihood(circles, 0.8 * np.array([labels[0]["color"]]), labels,
                                                        camera).argmax(1), [2])


def test_no_colour_measured_leaves_the_size(world):
    params, camera, _ = world
    labels = label_table("material", params["world"])
    circles = buffers(np.full((3, 1, 2), 60.0), float(camera.sphere_radius_px(labels[1]["radius"])))
    like = appearance_likelihood(circles, np.zeros((1, 3)), labels, camera)[0]
    np.testing.assert_allclose(like[1], like[4])  # the two materials of that radius, alike
    assert like[1] > 50 * like[[0, 2, 3, 5]].max()


def test_label_evidence_maps_labels_to_their_friction(world):
    params, camera, replay = world
    labels = label_table("mass_friction", params["world"])  # label 3k + i
    t = np.arange(3.0)[:, None]
    r_px = float(camera.sphere_radius_px(labels[1]["radius"]))
    high = replay.rolling_decelerations(np.array([r_px]))[0, 1]
    circles = buffers(np.stack([60 + 6.0 * t * [1, 0] - 0.5 * high * t**2 * [1, 0]], axis=1), r_px)
    like = np.prod(label_evidence(circles, 0.8 * np.array([labels[0]["color"]]), labels, replay, camera), axis=0)[0]
    assert like.argmax() == 4  # radius 0.07 and the high friction
    unsorted = Replay(camera, {**params["world"], "rolling_frictions": [0.01, 0.0001]}, 30)
    np.testing.assert_allclose(np.prod(label_evidence(circles, 0.8 * np.array([labels[0]["color"]]), labels,
                                                      unsorted, camera), axis=0)[0], like)
