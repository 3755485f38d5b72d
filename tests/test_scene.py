"""Each setting's sampling rules, and placement that cannot succeed."""

import numpy as np
import pytest

from pipeline.errors import ConfigError
from pipeline.scene import SETTINGS, check_placement, label_table, sample_scene


def draw(params, setting, n=400, num_balls=3):
    rng = np.random.default_rng(0)
    return [b for _ in range(n // num_balls)
            for b in sample_scene(rng, setting, params["world"], num_balls, 2.5)[0]]


def test_label_counts(params):
    assert [len(label_table(s, params["world"])) for s in SETTINGS] == [3, 2, 6, 6]


def test_mass_radius_tied_colour_fixed(params):
    w = params["world"]
    for b in draw(params, "mass"):
        assert (b.radius, b.mass) == (w["radii"][b.label], w["masses"][b.label])
        assert list(b.color) == w["palette"][w["fixed_color_index"]]
        assert b.rolling_friction == w["rolling_frictions"][0]


def test_friction_fixes_everything_but_friction(params):
    w = params["world"]
    balls = draw(params, "friction")
    assert {b.label for b in balls} == {0, 1}
    for b in balls:
        assert b.rolling_friction == w["rolling_frictions"][b.label]
        assert b.radius == w["radii"][w["fixed_radius_index"]] and b.mass == w["masses"][w["fixed_mass_index"]]
        assert list(b.color) == w["palette"][w["fixed_color_index"]]
        # The fixed dynamics are the recorded constants.
        assert (b.lateral_friction, b.spinning_friction, b.restitution) == (
            w["lateral_friction"], w["spinning_friction"], w["restitution"])


def test_material_colour_map(params):
    w = params["world"]
    balls = draw(params, "material", n=900)
    assert {b.label for b in balls} == set(range(6))
    for b in balls:
        i, k = b.label % 3, b.label // 3
        assert list(b.color) == w["palette"][3 * k + i]  # C(3(k-1) + (i-1)), 1-based in the thesis
        assert (b.radius, b.mass, b.rolling_friction) == (w["radii"][i], w["masses"][i], w["rolling_frictions"][k])


def test_mass_friction_independent(params):
    w = params["world"]
    balls = draw(params, "mass_friction", n=1200)
    counts = np.bincount([b.label for b in balls], minlength=6)
    assert counts.min() > 0.1 * len(balls)  # all six (i, k) pairs occur
    for b in balls:
        assert list(b.color) == w["palette"][w["fixed_color_index"]]


def test_start_state(params):
    rng = np.random.default_rng(1)
    for _ in range(50):
        balls, pos, vel = sample_scene(rng, "mass", params["world"], 5, 2.5)
        r = np.array([b.radius for b in balls])
        assert np.all(np.abs(pos[:, :2]) <= 0.5 - r[:, None]) and np.allclose(pos[:, 2], r)
        d = np.hypot(*(pos[:, None, :2] - pos[None, :, :2]).transpose(2, 0, 1))
        assert np.all(d[np.triu_indices(5, 1)] > (r[:, None] + r[None, :])[np.triu_indices(5, 1)])
        assert np.all(np.abs(vel[:, :2]) < 2.5) and np.all(vel[:, 2] == 0)


def test_impossible_placement_is_refused(params):
    with pytest.raises(ConfigError, match="generate.num_balls"):
        check_placement("mass", params["world"], 40)
    params["world"]["radii"] = [0.04, 0.07, 0.6]
    with pytest.raises(ConfigError, match="world.radii"):
        check_placement("mass", params["world"], 1)
    check_placement("friction", params["world"] | {"radii": [0.04, 0.07, 0.09]}, 7)
