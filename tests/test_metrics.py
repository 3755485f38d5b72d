"""Metrics against hand-computed values (section 4.3 of the thesis).

Expected IoUs come from circular-segment geometry, not from the lens formula the
code uses: a chord that subtends an angle theta at the centre of a circle of
radius r cuts off a segment of area r^2 (theta - sin theta) / 2, and a lens is
the sum of the two segments on either side of the common chord.
"""

import math
import warnings

import numpy as np
import pytest

from pipeline.metrics import (
    DetectionTally,
    circle_iou,
    detection_scores,
    iou_matrix,
    match,
    mean_l1,
    mean_sd,
    recon_mse,
    spread,
)

PI = math.pi
SQ3 = math.sqrt(3.0)


def no_warnings(fn, *args, **kwargs):
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        return fn(*args, **kwargs)


# ------------------------------------------------------------------ circle_iou


def test_unit_circles_at_distance_one():
    # Centres 1 apart, radius 1: the centres and an intersection point form an
    # equilateral triangle, so each chord subtends 2*pi/3; each segment is
    # (2pi/3 - sqrt(3)/2)/2, the lens is 2pi/3 - sqrt(3)/2 ~ 1.228370.
    inter = 2 * PI / 3 - SQ3 / 2
    union = 2 * PI - inter  # ~ 5.054815
    assert circle_iou([0, 0, 1], [1, 0, 1]) == pytest.approx(inter / union, rel=1e-12)
    assert inter / union == pytest.approx(0.243010, abs=1e-6)


def test_unit_circles_at_distance_sqrt2():
    # Centres sqrt(2) apart, radius 1: the intersection points are at right
    # angles from each centre; each segment (pi/2 - 1)/2, lens pi/2 - 1.
    inter = PI / 2 - 1
    expected = inter / (2 * PI - inter)  # = (pi/2 - 1)/(3pi/2 + 1) ~ 0.570796/5.712389 ~ 0.099923
    assert circle_iou([0, 0, 1], [1, 1, 1]) == pytest.approx(expected, rel=1e-12)
    assert expected == pytest.approx(0.0999225, abs=1e-6)


def test_unequal_radii_lens():
    # r1 = 1, r2 = sqrt(3), d = 2: a 1-sqrt(3)-2 right triangle. At centre 1 the
    # half-angle is pi/3 (chord subtends 2pi/3), at centre 2 it is pi/6 (pi/3).
    # segment 1 = (2pi/3 - sqrt(3)/2)/2, segment 2 = 3 (pi/3 - sqrt(3)/2)/2,
    # lens = 5pi/6 - sqrt(3) ~ 0.885893, union = 4pi - lens = 19pi/6 + sqrt(3).
    inter = 5 * PI / 6 - SQ3
    expected = inter / (19 * PI / 6 + SQ3)
    assert circle_iou([0, 0, 1], [2, 0, SQ3]) == pytest.approx(expected, rel=1e-12)
    assert circle_iou([5, 7, SQ3], [5, 5, 1]) == pytest.approx(expected, rel=1e-12)


def test_identical_circles():
    assert circle_iou([0.3, -0.2, 0.07], [0.3, -0.2, 0.07]) == 1.0
    assert circle_iou([100, 100, 12], [100, 100, 12]) == 1.0


def test_disjoint_and_tangent():
    assert circle_iou([0, 0, 1], [3, 0, 1]) == 0.0
    assert circle_iou([0, 0, 1], [2, 0, 1]) == 0.0  # externally tangent
    assert circle_iou([0, 0, 1], [0, 3, 2]) == 0.0  # tangent, unequal radii


def test_contained():
    # r = 1 inside r = 2: intersection pi, union 4pi -> 1/4.
    assert circle_iou([0, 0, 1], [0, 0, 2]) == pytest.approx(0.25, rel=1e-15)
    assert circle_iou([1, 0, 1], [0, 0, 2]) == pytest.approx(0.25, rel=1e-15)  # internally tangent
    assert circle_iou([0.5, 0.2, 1], [0, 0, 2]) == pytest.approx(0.25, rel=1e-15)
    assert circle_iou([0, 0, 3], [0, 0, 1]) == pytest.approx(1 / 9, rel=1e-15)


def test_continuity_at_the_case_boundaries():
    # Just inside tangency the lens is tiny; just outside containment it is ~pi.
    eps = 1e-9
    near_tangent = no_warnings(circle_iou, [0, 0, 1], [2 - eps, 0, 1])
    assert 0.0 <= near_tangent < 1e-9
    near_contained = no_warnings(circle_iou, [1 + eps, 0, 1], [0, 0, 2])
    assert near_contained == pytest.approx(0.25, abs=1e-6)
    near_identical = no_warnings(circle_iou, [eps, 0, 1], [0, 0, 1])
    assert near_identical == pytest.approx(1.0, abs=1e-6)


def test_zero_radius():
    assert no_warnings(circle_iou, [0, 0, 0], [0, 0, 0]) == 0.0
    assert no_warnings(circle_iou, [0, 0, 0], [0, 0, 1]) == 0.0
    assert no_warnings(circle_iou, [0.5, 0, 0], [0, 0, 1]) == 0.0
    assert no_warnings(circle_iou, [5, 0, 0], [0, 0, 1]) == 0.0


def test_negative_radius_raises():
    with pytest.raises(ValueError, match="radius"):
        circle_iou([0, 0, -1], [0, 0, 1])


def test_bad_shape_raises():
    with pytest.raises(ValueError, match=r"\(\.\.\., 3\)"):
        circle_iou([0, 0], [0, 0, 1])


def test_symmetry_and_translation_scale_invariance():
    rng = np.random.default_rng(0)
    a = rng.uniform([-1, -1, 0], [1, 1, 1], size=(500, 3))
    b = rng.uniform([-1, -1, 0], [1, 1, 1], size=(500, 3))
    ab = no_warnings(circle_iou, a, b)
    np.testing.assert_allclose(no_warnings(circle_iou, b, a), ab, rtol=1e-12, atol=1e-15)
    shift = np.array([3.0, -2.0, 0.0])
    np.testing.assert_allclose(circle_iou(a + shift, b + shift), ab, atol=1e-9)
    np.testing.assert_allclose(circle_iou(a * 7.0, b * 7.0), ab, atol=1e-9)


def test_vectorised_and_broadcasting():
    c = np.array([[0, 0, 1], [1, 0, 1], [3, 0, 1], [0, 0, 2]], dtype=float)
    ref = [0, 0, 1]
    out = circle_iou(c, ref)
    assert out.shape == (4,)
    inter = 2 * PI / 3 - SQ3 / 2
    np.testing.assert_allclose(out, [1.0, inter / (2 * PI - inter), 0.0, 0.25], rtol=1e-12)
    grid = circle_iou(c[:, None, :], c[None, :, :])
    assert grid.shape == (4, 4)
    np.testing.assert_allclose(np.diag(grid), 1.0)
    np.testing.assert_allclose(grid, grid.T)
    assert circle_iou(c[None, :, None, :], c[None, None, :, :]).shape == (1, 4, 4)


def test_no_nan_no_warning_on_awkward_inputs():
    rng = np.random.default_rng(1)
    centres = rng.integers(-2, 3, size=(2000, 2)).astype(float) * 0.5  # many exact coincidences
    radii = rng.integers(0, 4, size=(2000, 1)).astype(float) * 0.5  # zeros included
    a = np.hstack([centres, radii])
    b = np.roll(a, 1, axis=0)
    out = no_warnings(circle_iou, a, b)
    assert np.all(np.isfinite(out))
    assert np.all((out >= 0) & (out <= 1))
    # tiny and huge scales
    assert no_warnings(circle_iou, [0, 0, 1e-12], [1e-12, 0, 1e-12]) == pytest.approx(0.243010, abs=1e-6)
    assert no_warnings(circle_iou, [1e8, 0, 1e8], [2e8, 0, 1e8]) == pytest.approx(0.243010, abs=1e-6)


def test_iou_matrix():
    gt = [[0, 0, 1], [10, 0, 1]]
    props = [[10, 0, 1], [0, 0, 2], [50, 50, 1]]
    m = iou_matrix(gt, props)
    assert m.shape == (2, 3)
    np.testing.assert_allclose(m, [[0, 0.25, 0], [1, 0, 0]], atol=1e-15)
    assert iou_matrix(np.zeros((0, 3)), props).shape == (0, 3)
    assert iou_matrix(gt, []).shape == (2, 0)
    with pytest.raises(ValueError, match="proposals"):
        iou_matrix(gt, [[1, 2, 3, 4]])


# ------------------------------------------------------------------- matching


def test_match_simple():
    gt = [[0, 0, 1], [10, 0, 1]]
    props = [[10, 0, 1], [0, 0, 1.05], [50, 50, 1]]
    # (0,0,1) vs (0,0,1.05): concentric, IoU = 1/1.05^2 = 1/1.1025 ~ 0.907029 > 0.8
    assert match(gt, props) == [(0, 1, pytest.approx(1 / 1.1025)), (1, 0, 1.0)]


def test_best_proposal_shared_by_two_gts_matches_only_the_first():
    # Two ground truths on the same spot (overlapping ground truth): proposal 0
    # is the best (IoU 1) for both. gt 0 takes it; gt 1's best is taken, so it
    # is a false negative even though proposal 1 (concentric, r 1.05,
    # IoU 1/1.1025 ~ 0.907) would pass: the thesis's rule has no fall back.
    gt = [[0, 0, 1], [0, 0, 1]]
    props = [[0, 0, 1], [0, 0, 1.05]]
    assert match(gt, props) == [(0, 0, 1.0)]
    # Global greedy: (0,0) first (IoU 1, tie with (1,0) broken by gt index), then
    # (1,1) is the best remaining pair.
    assert match(gt, props, greedy=True) == [(0, 0, 1.0), (1, 1, pytest.approx(1 / 1.1025))]


def test_gt_order_decides_who_gets_the_shared_proposal():
    # gt A = (0,0,1) and B = (0,0,1.1) both like proposal P = (0,0,1.05) best.
    # IoU(A,P) = 1/1.1025 ~ 0.9070, IoU(B,P) = 1.1025/1.21 ~ 0.9112.
    # Proposal Q = (0,0,1.2) is a worse fit for both.
    a, b = [0, 0, 1], [0, 0, 1.1]
    p, q = [0, 0, 1.05], [0, 0, 1.2]
    # IoU(A,Q) = 1/1.44 ~ 0.694, IoU(B,Q) = 1.21/1.44 ~ 0.840: P is best for both.
    assert match([a, b], [p, q]) == [(0, 0, pytest.approx(1 / 1.1025))]
    assert match([b, a], [p, q]) == [(0, 0, pytest.approx(1.1025 / 1.21))]
    # greedy: (B,P) 0.911 first, then (A,P) blocked, (B,Q) blocked, A has nothing else > 0.8
    assert match([a, b], [p, q], greedy=True) == [(1, 0, pytest.approx(1.1025 / 1.21))]


def test_iou_exactly_at_threshold_is_not_a_match():
    # Concentric r = 2 and r = sqrt(5): IoU = 4/5 = 0.8 (exactly, in floats too).
    gt, prop = [[0, 0, 2]], [[0, 0, math.sqrt(5)]]
    assert iou_matrix(gt, prop)[0, 0] == 0.8  # premise
    assert match(gt, prop) == []
    assert match(gt, prop, greedy=True) == []
    assert match(gt, prop, threshold=0.79) == [(0, 0, 0.8)]
    # the same with a threshold equal to whatever the IoU is
    v = float(circle_iou([0, 0, 1], [0.1, 0, 1]))
    assert match([[0, 0, 1]], [[0.1, 0, 1]], threshold=v) == []
    assert match([[0, 0, 1]], [[0.1, 0, 1]], threshold=np.nextafter(v, 0)) == [(0, 0, v)]


def test_best_below_threshold_is_no_match_and_ties_go_to_lowest_index():
    assert match([[0, 0, 1]], [[1, 0, 1]]) == []  # IoU ~ 0.243
    # two identical proposals: the first one is taken
    assert match([[0, 0, 1]], [[0, 0, 1], [0, 0, 1]]) == [(0, 0, 1.0)]


def test_match_empty():
    assert match([], [[0, 0, 1]]) == []
    assert match([[0, 0, 1]], np.zeros((0, 3))) == []
    assert match([], []) == []


def test_match_returns_plain_python_types():
    ((i, j, v),) = match([[0, 0, 1]], [[0, 0, 1]])
    assert type(i) is int and type(j) is int and type(v) is float


# ------------------------------------------------------------------ detection


def test_detection_scores_hand_tally():
    # TP 3, FP 1, FN 2: accuracy 3/6, recall 3/5, precision 3/4,
    # F1 = 2 (3/4)(3/5) / (3/4 + 3/5) = 0.9 / 1.35 = 2/3.
    s = detection_scores(3, 1, 2, [1.0, 0.9, 0.8])
    assert s == pytest.approx(dict(accuracy=0.5, recall=0.6, precision=0.75, f1=2 / 3, miou=0.9))


def test_detection_scores_empty_cases():
    assert detection_scores(0, 0, 0, []) == dict(accuracy=1.0, recall=1.0, precision=1.0, f1=1.0, miou=1.0)
    # nothing proposed, 2 expected: precision 0/0 -> 0, recall 0, F1 0, no matches -> miou 0
    assert detection_scores(0, 0, 2, []) == dict(accuracy=0.0, recall=0.0, precision=0.0, f1=0.0, miou=0.0)
    # nothing expected, 2 proposed
    assert detection_scores(0, 2, 0, []) == dict(accuracy=0.0, recall=0.0, precision=0.0, f1=0.0, miou=0.0)
    s = no_warnings(detection_scores, 2, 0, 0, [1.0, 0.5])
    assert s == dict(accuracy=1.0, recall=1.0, precision=1.0, f1=1.0, miou=0.75)


def test_detection_scores_bad_input():
    with pytest.raises(ValueError, match="one IoU per true positive"):
        detection_scores(2, 0, 0, [1.0])
    with pytest.raises(ValueError, match=">= 0"):
        detection_scores(1, -1, 0, [1.0])


def test_detection_tally_over_frames():
    t = DetectionTally()
    # frame 1: 3 spheres; proposals: exact twin of gt 0, concentric r 1.05 for
    # gt 1 (IoU 1/1.1025), one proposal far away (FP); gt 2 missed (FN).
    f1 = t.add(
        [[0, 0, 1], [10, 0, 1], [20, 0, 1]],
        [[0, 0, 1], [10, 0, 1.05], [50, 50, 1]],
    )
    assert f1 == [(0, 0, 1.0), (1, 1, pytest.approx(1 / 1.1025))]
    # frame 2: one sphere, nothing proposed (FN)
    assert t.add([[0, 0, 1]], np.zeros((0, 3))) == []
    # frame 3: empty scene, empty proposals (counts nothing)
    assert t.add([], []) == []
    assert (t.tp, t.fp, t.fn, t.frames) == (2, 1, 2, 3)
    # accuracy 2/5, recall 2/4, precision 2/3, F1 = 2(2/3)(1/2)/(7/6) = 4/7,
    # miou = (1 + 1/1.1025)/2
    assert t.scores() == pytest.approx(
        dict(accuracy=0.4, recall=0.5, precision=2 / 3, f1=4 / 7, miou=(1 + 1 / 1.1025) / 2)
    )


def test_detection_tally_threshold_and_greedy_pass_through():
    gt = [[0, 0, 1], [0, 0, 1]]
    props = [[0, 0, 1], [0, 0, 1.05]]
    assert DetectionTally().add(gt, props) == [(0, 0, 1.0)]
    assert len(DetectionTally(greedy=True).add(gt, props)) == 2
    assert DetectionTally(threshold=0.95).add([[0, 0, 1]], [[0, 0, 1.05]]) == []


# ----------------------------------------------------------- errors and images


def test_mean_l1():
    pred = [[1, 2], [0, 0]]
    true = [[0, 0], [3, -4]]
    np.testing.assert_array_equal(mean_l1(pred, true), [3, 7])  # |1|+|2|, |-3|+|4|
    # (T, n, 2) trajectories against (n, 2): broadcasts
    traj = np.zeros((5, 2, 2))
    assert mean_l1(traj, true).shape == (5, 2)
    with pytest.raises(ValueError, match=r"\(\.\.\., 2\)"):
        mean_l1([[1, 2, 3]], [[1, 2, 3]])


def test_recon_mse_hand_cases():
    a = np.zeros((2, 2, 3))
    b = a.copy()
    b[0, 1] = (1, 0, 0)  # one of 4 pixels off by (1,0,0): ||.||^2 = 1, mean 1/4
    assert recon_mse(a, b) == 0.25
    assert recon_mse(b, a) == 0.25
    assert recon_mse(a, a) == 0.0
    # summed over channels, not averaged: (0.5, 0.5, 0) in one of 2 pixels:
    # (0.25 + 0.25)/2 = 0.25 (a per-value mean would give 0.5/6)
    c, d = np.zeros((1, 2, 3)), np.zeros((1, 2, 3))
    d[0, 0] = (0.5, 0.5, 0.0)
    assert recon_mse(c, d) == pytest.approx(0.25)
    # uint8 -> /255: one white pixel against black in a 2x2: (1+1+1)/4 = 0.75
    u = np.zeros((2, 2, 3), np.uint8)
    w = u.copy()
    w[1, 1] = 255
    assert recon_mse(u, w) == pytest.approx(0.75)
    assert recon_mse(u, w.astype(float) / 255) == pytest.approx(0.75)  # mixed dtypes


def test_recon_mse_bad_input():
    with pytest.raises(ValueError, match="shape"):
        recon_mse(np.zeros((2, 2, 3)), np.zeros((2, 3, 3)))
    with pytest.raises(ValueError, match=r"\[0, 1\]"):
        recon_mse(np.zeros((2, 2, 3)), np.full((2, 2, 3), 255.0))
    with pytest.raises(ValueError, match="dtype"):
        recon_mse(np.zeros((2, 2, 3), np.int64), np.zeros((2, 2, 3), np.int64))


def test_spread_adds_the_median_and_the_tail():
    s = spread(list(range(1, 11)) + [1000.0])  # one window that fails badly
    assert s["median"] == 6.0 and s["p10"] == 2.0 and s["p90"] == 10.0
    assert s["mean"] == pytest.approx(1055 / 11) and s["sd"] > s["mean"]  # the mean and the SD follow the outlier
    with pytest.raises(ValueError, match="no values"):
        spread([])


def test_mean_sd():
    # mean 2.5; deviations -1.5 -0.5 0.5 1.5, squares sum 5, /4 -> sd sqrt(1.25)
    # (a sample sd, ddof=1, would be sqrt(5/3))
    s = mean_sd([1, 2, 3, 4])
    assert s == pytest.approx({"mean": 2.5, "sd": math.sqrt(1.25)})
    assert type(s["mean"]) is float and type(s["sd"]) is float
    assert mean_sd([[7.0]]) == {"mean": 7.0, "sd": 0.0}
    with pytest.raises(ValueError, match="no values"):
        mean_sd([])
    with pytest.raises(ValueError, match="finite"):
        mean_sd([1.0, float("nan")])
