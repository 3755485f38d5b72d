"""Sphere detection: our detector against the targets on real renders, the thesis's detector, hand-made cases."""

from __future__ import annotations

import functools

import cv2
import numpy as np
import pytest

from pipeline.camera import Camera
from pipeline.detection import detect, detect_thesis, fit_circle, refine_circle, whole_distances
from pipeline.generate import simulate
from pipeline.metrics import DetectionTally
from tests.conftest import composed

SETTINGS = ["mass", "friction", "material", "mass_friction"]
SIMS = 5  # val sims per setting (quality targets are held on val, never test), every frame: 300 frames, 900 spheres (1.5 ms a frame)
COLOUR = (186, 76, 64)  # palette colour 0 in RGB


@functools.lru_cache(maxsize=None)
def rendered(setting: str, num_balls: int = 3):
    """[(frame, true circles (n, 3))] for the first SIMS val sims, default params (256x256)."""
    params = composed([f"generate.num_balls={num_balls}"])
    out = []
    for i in range(SIMS):
        info, states, frames, _ = simulate(params, setting, "val", i)
        cam = Camera.from_json(info["camera"])
        radii = cam.sphere_radius_px(np.array([info[str(k)]["radius"] for k in range(info["num_balls"])]))
        for j, rgb in enumerate(frames):
            out.append((rgb, np.column_stack([cam.project(states[:, j, :3]), radii])))
    return out


def score(data, detector):
    tally, centre, radius = DetectionTally(), [], []
    for rgb, gt in data:
        prop = detector(rgb)
        assert prop.shape[1:] == (3,) and prop.dtype == float
        for i, j, _ in tally.add(gt, prop):
            centre.append(np.hypot(*(prop[j, :2] - gt[i, :2])))
            radius.append(abs(prop[j, 2] - gt[i, 2]))
    return tally.scores(), np.mean(centre), np.mean(radius)


def white(h=128, w=128):
    return np.full((h, w, 3), 255, np.uint8)


def disc(img, cx, cy, r, colour=COLOUR):
    """Fill the pixels whose centres lie inside the circle (what the renderer does: no antialiasing)."""
    yy, xx = np.mgrid[: img.shape[0], : img.shape[1]]
    img[(xx - cx) ** 2 + (yy - cy) ** 2 <= r * r] = colour
    return img


def cv_disc(img, cx, cy, r, colour=COLOUR):
    """cv2.circle, filled, with 8 fractional bits for a sub-pixel centre; it draws ~0.45 px wide of r."""
    cv2.circle(img, (round(cx * 256), round(cy * 256)), round(r * 256), colour, -1, cv2.LINE_8, 8)
    return img


def assert_circles(found, expected, centre_tol, radius_tol):
    """One found circle per expected one (nearest centre), within the tolerances (px)."""
    expected = np.asarray(expected, float)
    assert found.shape == expected.shape, found
    nearest = np.argmin(np.hypot(*(expected[:, None, :2] - found[None, :, :2]).transpose(2, 0, 1)), axis=1)
    assert len(set(nearest)) == len(expected), found
    found = found[nearest]
    assert np.hypot(*(found[:, :2] - expected[:, :2]).T).max() < centre_tol, found
    assert np.abs(found[:, 2] - expected[:, 2]).max() < radius_tol, found


# ----------------------------------------------------------------- real renders


@pytest.mark.parametrize("setting", SETTINGS)
def test_ours_meets_targets_on_rendered_sims(setting):
    s, centre, radius = score(rendered(setting), detect)
    assert s["f1"] >= 0.995 and s["miou"] >= 0.97, s
    assert centre <= 0.2 and radius <= 0.15, (centre, radius)


def test_ours_with_seven_balls():
    """7 balls touch and overhang often (and some hop well above the floor)."""
    s, centre, _ = score(rendered("mass", 7), detect)
    assert s["f1"] >= 0.99 and s["miou"] >= 0.97, s
    assert centre <= 0.2


def test_thesis_detector_returns_plausible_circles():
    data = rendered("mass")
    s, centre, radius = score(data, detect_thesis)
    # It misses spheres at a wall and touching spheres (see detect_thesis), but what it
    # reports is right: a sphere of the data (r 10..23 px), to about half a pixel.
    assert s["precision"] >= 0.95 and 0.5 <= s["recall"] < 1.0, s
    assert centre < 0.3 and radius < 0.7, (centre, radius)
    found = np.concatenate([detect_thesis(rgb) for rgb, _ in data[::10]])
    assert ((found[:, 2] > 8) & (found[:, 2] < 26)).all()


def test_detect_is_fast():
    """Loose bound (the CPU may be shared); benchmarks/detection_quality.py measures it (~1 ms)."""
    import time

    frames = [rgb for rgb, _ in rendered("mass", 7)[:60]]
    t0 = time.perf_counter()
    for rgb in frames:
        detect(rgb)
    assert (time.perf_counter() - t0) / len(frames) < 0.02


# ----------------------------------------------------------------- hand-made


def test_two_touching_same_colour_discs_give_two_subpixel_circles():
    img = white()
    cv_disc(img, 40.3, 60.7, 18.0)
    cv_disc(img, 40.3 + 36.4, 60.7 + 0.6, 18.0)  # centres r1 + r2 apart: one blob of one colour
    # cv2.circle draws about r + 0.45, hence the radius reference.
    assert_circles(detect(img), [[40.3, 60.7, 18.45], [76.7, 61.3, 18.45]], centre_tol=0.25, radius_tol=0.2)


def test_overhang_small_sphere_partly_hidden_under_large_one():
    """A 23 px sphere touching a 10 px one from above: centres 2 sqrt(r1 r2) apart, less than r1 + r2."""
    d = 2 * np.sqrt(23.06 * 10.24)
    img = disc(disc(white(), 50.2, 64.4, 23.06), 50.2 + d * 0.8, 64.4 + d * 0.6, 10.24)
    assert_circles(detect(img), [[50.2, 64.4, 23.06], [50.2 + d * 0.8, 64.4 + d * 0.6, 10.24]], 0.15, 0.15)
    assert len(detect_thesis(img)) == 0  # one non-convex blob: the thesis's convexity filter drops it


def test_sphere_deep_under_an_airborne_neighbour_shows_a_cap():
    """A hop puts a small sphere's centre inside the big disc: no distance-transform peak, still found."""
    img = disc(disc(white(), 60.0, 60.0, 17.93), 60.0 + 16.4, 60.0 + 4.0, 10.24)
    assert_circles(detect(img), [[60.0, 60.0, 17.93], [76.4, 64.0, 10.24]], 0.4, 0.4)


def test_three_in_a_row_against_a_wall():
    d = 2 * np.sqrt(17.93 * 10.24)  # the small one sits under the lower big one's overhang
    truth = [(17.43, 40.2, 17.93), (17.43, 76.06, 17.93), (17.43 + d * 0.643, 76.06 + d * 0.766, 10.24)]
    img = white()
    for c in truth:
        disc(img, *c)
    assert_circles(detect(img), truth, 0.15, 0.15)


@pytest.mark.parametrize("overshoot", [0.0, 0.3, 1.0, 3.0])
def test_disc_clipped_by_the_image_border(overshoot):
    """A sphere against a wall reaches the image edge at -0.5 px; perspective and hops clip it a little more."""
    r = 17.93
    img = disc(white(), r - 0.5 - overshoot, 70.3, r)
    assert_circles(detect(img), [[r - 0.5 - overshoot, 70.3, r]], 0.1, 0.1)
    img = disc(white(), 100.2, 127.5 - r + overshoot, r)  # bottom wall
    assert_circles(detect(img), [[100.2, 127.5 - r + overshoot, r]], 0.1, 0.1)


def test_thesis_detector_loses_spheres_that_touch_the_border():
    img = disc(white(), 17.93 - 0.5, 70.3, 17.93)
    assert len(detect_thesis(img)) == 0
    assert len(detect(img)) == 1


def test_single_free_disc_is_exact_to_a_few_hundredths():
    rng = np.random.default_rng(0)
    for r in (10.24, 17.93, 23.06):
        cx, cy = rng.uniform(40, 88, 2)
        assert_circles(detect(disc(white(), cx, cy, r)), [[cx, cy, r]], 0.05, 0.05)


def test_refine_circle_pins_a_disc_closer_than_its_moments():
    """On discs drawn at random sub-pixel centres, the boundary pixels' sides pin the centre to half (10 px) to a
    third (23 px) of the moments' error (what `detect` refines them with); and it only refines: never more than 0.5 px."""
    rng = np.random.default_rng(1)
    for r in (10.24, 23.06):
        moments, refined = [], []
        for _ in range(40):
            cx, cy = rng.uniform(40, 88, 2)
            m = (disc(white(), cx, cy, r)[..., 0] != 255).astype(np.uint8)
            mom = cv2.moments(m, binaryImage=True)
            c = np.array([mom["m10"] / mom["m00"], mom["m01"] / mom["m00"], np.sqrt(mom["m00"] / np.pi)])
            out = refine_circle(m, c)
            assert np.abs(out - c).max() <= 0.5
            moments.append(np.hypot(c[0] - cx, c[1] - cy))
            refined.append(np.hypot(out[0] - cx, out[1] - cy))
            assert abs(out[2] - r) < 0.1
        assert np.mean(refined) < 0.6 * np.mean(moments), (r, np.mean(refined), np.mean(moments))


def test_empty_white_image_gives_no_detections():
    for det in (detect, detect_thesis):
        out = det(white())
        assert out.shape == (0, 3) and out.dtype == float


def test_noise_below_min_radius_is_ignored():
    img = disc(white(), 90.0, 30.0, 18.0)
    img[100:102, 20:22] = (0, 0, 0)  # a 2x2 speck
    disc(img, 60.0, 110.0, 2.0)  # a dot of radius 2 < min_radius 3
    img[0, 64] = (10, 10, 10)  # a single pixel on the border
    assert_circles(detect(img), [[90.0, 30.0, 18.0]], 0.1, 0.1)
    assert len(detect(img, min_radius=1.5)) == 2  # the dot comes back when allowed


def test_a_line_does_not_break_the_fits():
    img = white()
    img[50, 10:60] = (0, 0, 0)  # collinear boundary points
    img[0:3, 70:120] = (0, 0, 0)  # a strip along the border
    out = detect(img)
    assert out.shape[1] == 3 and np.isfinite(out).all()


def test_fit_circle_recovers_a_partial_arc():
    t = np.linspace(0.2, 2.0, 40)  # about 100 degrees of arc
    pts = np.column_stack([5.0 + 12.0 * np.cos(t), -3.0 + 12.0 * np.sin(t)])
    np.testing.assert_allclose(fit_circle(pts), [5.0, -3.0, 12.0], atol=1e-6)



def test_whole_distances_undo_an_ulp_of_float32_rounding():
    """Seeds break ties between equal distance-transform peaks: an ulp either way must not matter."""
    exact = np.sqrt(np.arange(0, 2000, dtype=np.float64))
    f32 = exact.astype(np.float32)
    for shifted in (f32, np.nextafter(f32, np.float32(np.inf)), np.nextafter(f32, np.float32(0))):
        np.testing.assert_array_equal(whole_distances(np.abs(shifted)), exact)
    m = np.zeros((40, 60), np.uint8)
    cv2.circle(m, (20, 20), 12, 1, -1)
    cv2.circle(m, (40, 20), 12, 1, -1)  # two equal discs: two equal peaks
    dt = whole_distances(cv2.distanceTransform(m, cv2.DIST_L2, cv2.DIST_MASK_PRECISE))
    assert dt[20, 20] == dt[20, 40] == np.sqrt(np.rint(dt[20, 20] ** 2))
