"""The motion model of the buffer centres, and the physics our velocity knows (one frame of PyBullet).

Our velocity at t+q, from the buffer centres c(t+1) .. c(t+q) (`our_velocity`): while a sphere rolls,
the central difference (c(t+q) - c(t+q-2)) / 2 (the velocity at t+q-1, its error the centres' noise
halved) advanced one frame by the rolling deceleration of the world's rolling friction that best
explains the second difference; the quadratic-fit slope at t+q while it slides (after the start); and
the last displacement, or a one-frame physics replay, when the second difference is too large for
friction (a collision inside the buffer). Our labels (pipeline.evidence) read the same `buffer_motion`.
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np

from pipeline.launch import ROLLING

# Second differences (pixels per frame^2) that separate the regimes of our estimator.
SMOOTH = 0.25     # rolling deceleration is ~0.02 px/frame^2; centre noise gives ~0.1
COLLISION = 3.0   # sliding friction decelerates by at most mu_l g (~1.4 px/frame^2 at 256 px/m)
REPLAY_AGREEMENT = 1.5  # pixels (L1) between the replayed and the seen centre at t+q
# x mu_l g: a second difference above it is a collision (with the world's physics, `Replay`); below, friction. A
# sliding sphere's is mu_l g plus the centres' noise (~0.1 px/frame^2). The val numbers of 1.0, 1.25, 1.5 and 2.0:
# experiments/choices.json, "sliding_band" (1.25 has the lower step-20 error, 1.5 the lower step-1 error, by a
# sphere or two; README).
SLIDING_BAND = 1.5


class Motion(NamedTuple):
    """What the last three buffer centres say, per sphere: the one reading our velocity and our labels
    (pipeline.evidence) share."""
    second: np.ndarray   # (N, 2) second difference c3 - 2 c2 + c1
    central: np.ndarray  # (N, 2) central difference (c3 - c1) / 2: the velocity at t+q-1
    size: np.ndarray     # (N, 1) the second difference's largest component
    speed: np.ndarray    # (N,) |central|
    along: np.ndarray    # (N, 2) the direction of motion
    seen: np.ndarray     # (N,) deceleration along the motion


def buffer_motion(centres: np.ndarray) -> Motion:
    """centres (q >= 3, N, 2) -> Motion of the last three."""
    c1, c2, c3 = centres[-3], centres[-2], centres[-1]
    second = c3 - 2 * c2 + c1
    central = (c3 - c1) / 2
    speed = np.linalg.norm(central, axis=1)
    along = central / np.maximum(speed, 1e-12)[:, None]
    return Motion(second, central, np.abs(second).max(axis=1, keepdims=True), speed, along,
                  -(second * along).sum(axis=1))


def acting(decel: np.ndarray, seen: np.ndarray) -> np.ndarray:
    """(N,) of each sphere's rolling decelerations (N, K) the one nearest the deceleration seen (N,)."""
    return decel[np.arange(len(decel)), np.abs(decel - seen[:, None]).argmin(axis=1)]


def our_velocity(centres: np.ndarray, replay=None) -> np.ndarray:
    """Velocity at the last buffer frame from centres (q, N, 2); q >= 2.

    `replay(centres)`, if given, runs one frame of physics from t+q-1 and returns the
    simulated (velocity, centre) at t+q: a sphere whose second difference says it
    collided takes the simulated velocity when the simulation lands within
    REPLAY_AGREEMENT pixels of where it was seen.
    """
    last = centres[-1] - centres[-2]
    if len(centres) < 3:
        return last
    m = buffer_motion(centres)
    collision = COLLISION if replay is None else replay.collision
    v = np.where(m.size <= SMOOTH, m.central, np.where(m.size <= collision, m.central + m.second, last))
    if replay is not None:  # rolling: the world's rolling decelerations, one of which acts
        decel = replay.rolling_decelerations()  # (N, K) px / frame^2
        rolling = replay.rolling(m.size[:, 0], decel)
        a = acting(decel, m.seen)
        v[rolling] = (np.maximum(m.speed - a, 0.0)[:, None] * m.along)[rolling]
    collided = m.size[:, 0] > collision
    if replay is not None and collided.any():
        v_sim, c_sim = replay(centres)
        agree = collided & (np.abs(c_sim - centres[-1]).sum(axis=1) <= REPLAY_AGREEMENT)
        v[agree] = v_sim[agree]
    return v


def fitted_centre(centres: np.ndarray, radii_px: np.ndarray, replay) -> np.ndarray:
    """(N, 2) the centre at t+q fitted over every buffer frame (centres (q, N, 2); radii (N,)) where the whole
    buffer rolls:
    the least-squares line through the centres once the rolling deceleration our velocity picks is added back
    (c(s) + a s^2 / 2 along the motion is linear in s, the frames before t+q). Elsewhere (sliding, a collision,
    q < 3) the last centre: a sliding sphere's quadratic passes through its three centres. A line through q
    centres has ~(1 - 1/q)^(1/2) the error of the last one alone; on val it raised ours' detection mIoU at
    t+q with the buffer's radius (`window_proposals(fit=True)`; experiments/choices.json, "ablation")."""
    q = len(centres)
    out = centres[-1].copy()
    if q < 3 or not centres.shape[1]:
        return out
    second = np.abs(centres[2:] - 2 * centres[1:-1] + centres[:-2]).max(axis=(0, 2))  # (N,) the buffer's largest
    m = buffer_motion(centres)
    decel = replay.rolling_decelerations(radii_px)
    rolling = replay.rolling(second, decel)
    a = acting(decel, m.seen)
    s = np.arange(q) - (q - 1.0)  # frames before t+q
    straight = centres + 0.5 * a[None, :, None] * s[:, None, None] ** 2 * m.along[None]
    design = np.column_stack([np.ones(q), s])
    fit = np.linalg.lstsq(design, straight.reshape(q, -1), rcond=None)[0][0].reshape(-1, 2)
    out[rolling] = fit[rolling]
    return out


class Replay:
    """What our velocity knows of the world's physics (set `radii_px` per window).

    The rolling decelerations of the world's rolling frictions, the sliding one (above
    SLIDING_BAND times it, `collision`, a change of velocity is a collision), and one frame of PyBullet from t+q-1 with
    every sphere at its centre there (`__call__`). The state at t+q-1 is the last one
    before a collision inside the last frame: its velocity is the displacement from t+q-2, the spin that of rolling, the mass the
    one the world's sets tie to the nearest radius, the rolling friction the mean.
    """

    def __init__(self, camera, world: dict, fps: int, rolling_frictions=None):
        """rolling_frictions: those a setting's spheres can have (default: all of the world's)."""
        self.camera, self.world, self.fps = camera, world, fps
        self.rolling_frictions = np.asarray(world["rolling_frictions"] if rolling_frictions is None
                                            else sorted(set(rolling_frictions)), dtype=float)
        self.px = camera.pixels_per_metre / fps**2  # m/s^2 -> px/frame^2
        self.sliding = float(world["lateral_friction"]) * float(world["gravity"]) * self.px  # mu_l g
        self.collision = SLIDING_BAND * self.sliding
        self.radii_px = np.zeros(0)

    def rolling_decelerations(self, radii_px: np.ndarray | None = None) -> np.ndarray:
        """(N, K): a solid sphere rolling against rolling friction c decelerates by (5/7) c g / r
        (radii in pixels, default the window's `radii_px`)."""
        radii = self.camera.sphere_radius_m(self.radii_px if radii_px is None else radii_px)
        return ROLLING * self.rolling_frictions[None, :] * float(self.world["gravity"]) / radii[:, None] * self.px

    def rolling(self, size: np.ndarray, decel: np.ndarray) -> np.ndarray:
        """(N,) whether a second difference of this size (N,) is rolling, not sliding: nearer to the
        largest rolling deceleration (N, K) than to the sliding one."""
        return size <= (decel.max(axis=1) + self.sliding) / 2

    def __call__(self, centres: np.ndarray):
        from pipeline.physics import Ball, World, rolling_spin

        cam, w = self.camera, self.world
        radii = cam.sphere_radius_m(self.radii_px)
        pos = cam.sphere_centre(centres[-2], radii)
        vel = cam.velocity_to_world(centres[-2], centres[-2] - centres[-3], radii, self.fps)
        sets = np.asarray(w["radii"])
        balls = [Ball(label=0, color=(0.5, 0.5, 0.5), radius=float(r),
                      mass=float(w["masses"][int(np.argmin(np.abs(sets - r)))]),
                      rolling_friction=float(np.mean(w["rolling_frictions"])),
                      lateral_friction=float(w["lateral_friction"]), spinning_friction=float(w["spinning_friction"]),
                      restitution=float(w["restitution"])) for r in radii]
        with World(w, cam, balls, self.fps, sphere_segments=0) as sim:
            sim.reset(pos, vel, rolling_spin(vel, radii))
            sim.step_frame()
            state = sim.state()
        return (cam.velocity_to_pixels(state[:, 0:3], state[:, 7:10], self.fps), cam.project(state[:, 0:3]))
