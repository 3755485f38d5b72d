"""What a sphere's measurements say about its label: the evidence our estimator weighs the CNN by.

The label table ties each label to intrinsics (radius, colour, rolling friction). Each
function here returns (N, K) likelihoods of what was measured under K hypotheses, and our
label is the argmax of the CNN's probability times the motion's, the size's and the colour's
likelihood (`label_evidence`). A measurement that every label explains alike (the radius
in `friction`, the colour wherever the setting fixes it) changes nothing. Each likelihood
has a floor, so no single measurement outweighs the CNN without limit (a detection merged
with a neighbour, a graze the motion model does not know).
"""

from __future__ import annotations

import math

import numpy as np

from pipeline.launch import launch_deceleration
from pipeline.motion import SMOOTH, buffer_motion

# The motion (friction_likelihood): second differences of the buffer centres, px/frame^2.
ACCEL_SD = 0.075     # the noise of a second difference of centres good to ~0.03 px (the val sweep: experiments.choices)
SLIPPING = 0.1       # share of buffers with a slipping sphere (after the start or a collision)
OTHER = 0.05         # share the motion model does not explain (a collision, a graze)
OTHER_RANGE = 20.0   # px/frame^2: the spread of a collision's second difference, in each component
MOTION_FLOOR = 0.05  # the motion outweighs the CNN by at most 1 / MOTION_FLOOR (a rare slip, a bad centre)
REST_SPEED = 0.1     # px/frame: below it a sphere has come to rest
REST_FLOOR = 0.05    # rest weighs the frictions, but no surer than 1 / REST_FLOOR
# The share of buffers whose spheres have met nothing since their launch without spin (`launched`): there the
# launch says how each friction decelerates them (`launch_deceleration`; the val sweep: experiments.choices).
LAUNCH_SHARE = 0.75
# The motion tells the rolling frictions apart (`motion_tells`) where its likelihood of the likeliest is at least this
# many times the least likely's: where the report splits the labels (not a method choice; nothing reads it to decide).
TELLS = 2.0
# Size and colour (appearance_likelihood).
RADIUS_SD = 0.5      # px: circle fits are good to ~0.05 px; sizes of one set differ by >= 5 px
CHROMA_SD = 0.02     # of r, g, b / (r + g + b): shading scales a flat colour's brightness, not its chromaticity
APPEARANCE_FLOOR = 0.01

_erf = np.frompyfunc(math.erf, 1, 1)


def _pdf(x, mean, sd: float) -> np.ndarray:
    return np.exp(-0.5 * ((x - mean) / sd) ** 2) / (sd * math.sqrt(2 * math.pi))


def _cdf(z) -> np.ndarray:
    return 0.5 * (1 + _erf(np.asarray(z, dtype=float) / math.sqrt(2)).astype(float))


def _floored(x: np.ndarray, floor: float, top=1.0) -> np.ndarray:
    """x / top, in [0, 1], lifted to [floor, 1]: no hypothesis is ruled out by more than 1 / floor."""
    return (1 - floor) * x / top + floor


def friction_likelihood(circles: np.ndarray, replay, launched: float | None = None) -> np.ndarray:
    """(N, K): how well each of `replay.rolling_frictions` explains the motion of the buffer circles (q, N, 3).

    The second difference of the last three centres, along the first displacement d1 (s, a
    deceleration) and across it (p), under a mixture of what a sphere does in three frames:
    - rolls, decelerating by e_k = min(a_k, |d1|), where a_k = (5/7) c_k g / r (a sphere slower
      than a_k stops inside the buffer): s ~ N(e_k, ACCEL_SD);
    - slips (the share SLIPPING): slides at mu_l g throughout, or slides into rolling inside
      the buffer, which puts s anywhere between e_k and mu_l g (uniform);
    - something else (the share OTHER): s and p anywhere in +-OTHER_RANGE.
    Rolling and slipping keep to a line: p ~ N(0, ACCEL_SD). Each row is scaled to a maximum of
    one and floored by MOTION_FLOOR. A sphere at rest has stopped, which a friction does at a
    rate proportional to a_k, so rest also weighs each friction by a_k (floored by REST_FLOOR).
    Where the launch is known (`launched`: frames from the launch without spin to the last centre), a sphere
    that has met nothing since (the share LAUNCH_SHARE of the rolling and slipping ones) decelerates as
    `launch_deceleration` says for each friction: the rolling friction brakes the spin-up, so a sphere of the
    higher one slides for longer.
    A buffer shorter than three frames says nothing (all ones).
    """
    n, k = circles.shape[1], len(replay.rolling_frictions)
    if circles.shape[0] < 3 or n == 0:
        return np.ones((n, k))
    m = buffer_motion(circles[..., :2])
    # Read against the first displacement, the motion the deceleration acts on: the central
    # difference's direction is lost when a sphere bounces straight back.
    first = circles[-2, :, :2] - circles[-3, :, :2]
    d1 = np.linalg.norm(first, axis=1)[:, None]
    u = np.where(d1 > 1e-9, first / np.maximum(d1, 1e-12), m.along)
    s = -(m.second * u).sum(axis=1)[:, None]  # (N, 1) deceleration along the motion
    p = (m.second[:, 0] * u[:, 1] - m.second[:, 1] * u[:, 0])[:, None]  # and across it
    a = replay.rolling_decelerations(circles[-1, :, 2])  # (N, K)
    e = np.minimum(a, d1)
    slide, sd = replay.sliding, ACCEL_SD
    lo, hi = np.minimum(e, slide), np.maximum(e, slide)
    into_rolling = (_cdf((s - lo) / sd) - _cdf((s - hi) / sd)) / np.maximum(hi - lo, sd)
    sliding = _pdf(s, slide, sd)
    line = _pdf(p, 0.0, sd)
    like_s = (1 - SLIPPING - OTHER) * _pdf(s, e, sd) + SLIPPING * (into_rolling + sliding) / 2
    if launched is not None and launched >= 2 and LAUNCH_SHARE > 0:
        expected = launch_deceleration(m.speed, float(launched), slide, a)
        like_s = LAUNCH_SHARE * (1 - OTHER) * _pdf(s, expected, sd) + (1 - LAUNCH_SHARE) * like_s
    like = like_s * line + OTHER / (2 * OTHER_RANGE) ** 2
    like = _floored(like, MOTION_FLOOR, like.max(axis=1, keepdims=True))
    rest = (m.speed < REST_SPEED) & (m.size[:, 0] <= SMOOTH)  # slow, and not struck
    top = np.maximum(a.max(axis=1, keepdims=True), 1e-300)  # frictionless worlds: every a_k is 0
    like[rest] *= _floored(a, REST_FLOOR, top)[rest]
    return like


def appearance_likelihood(circles: np.ndarray, colours: np.ndarray, labels: list[dict], camera) -> np.ndarray:
    """(N, labels): how well each label's radius and colour explain each proposal's circle at t+q
    (circles (q, N, 3)) and mean colour (N, 3) in [0, 1].

    The radius is the label's sphere on the floor seen by the camera (Gaussian, RADIUS_SD); the
    colour is compared by chromaticity (Gaussian, CHROMA_SD each component), which the shading
    of a matte sphere under a white light keeps. Each is floored by APPEARANCE_FLOOR.
    """
    radius = np.array([float(row["radius"]) for row in labels])
    want_px = camera.sphere_radius_px(radius)  # (K,)
    size = np.exp(-0.5 * ((circles[-1, :, 2:3] - want_px[None, :]) / RADIUS_SD) ** 2)
    palette = np.array([row["color"] for row in labels], dtype=float)
    total = colours.sum(axis=1, keepdims=True)
    seen = colours / np.maximum(total, 1e-12)
    want = palette / palette.sum(axis=1, keepdims=True)
    colour = np.exp(-0.5 * (((seen[:, None, :] - want[None, :, :]) / CHROMA_SD) ** 2).sum(axis=2))
    colour[total[:, 0] <= 0] = 1.0  # nothing inside the circle to measure
    return _floored(size, APPEARANCE_FLOOR) * _floored(colour, APPEARANCE_FLOOR)


def friction_columns(labels: list[dict], replay) -> list[int]:
    """Each label's column among `replay.rolling_frictions` (KeyError: a friction the replay lacks)."""
    index = {float(f): j for j, f in enumerate(replay.rolling_frictions)}
    return [index[float(row["rolling_friction"])] for row in labels]


def motion_tells(motion: np.ndarray) -> np.ndarray:
    """(N,) whether the motion's likelihood (N, labels or frictions) tells the rolling frictions apart (TELLS):
    a sphere that slides through the buffer, or collides in it, decelerates alike under every one, and then the
    CNN alone decides its friction."""
    return motion.max(axis=1) >= TELLS * motion.min(axis=1)


def label_evidence(circles: np.ndarray, colours: np.ndarray, labels: list[dict], replay, camera,
                   launched: float | None = None) -> tuple[np.ndarray, np.ndarray]:
    """(motion, appearance), each (N, labels): the motion's likelihood of each label, and the size's and the
    colour's; a label's likelihood is their product."""
    return (friction_likelihood(circles, replay, launched)[:, friction_columns(labels, replay)],
            appearance_likelihood(circles, colours, labels, camera))
