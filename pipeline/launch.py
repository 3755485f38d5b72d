"""A solid sphere launched without spin: how it slides, spins up and starts rolling (the one owner of that model).

Sliding friction (`sliding` = mu_l g) slows the sphere by mu_l g and spins it up at (5/2) mu_l g / r. Its
rolling friction c, a torque c m g against the spin in Bullet, spins it down at (5/2) c g / r^2 (`braking`
= c g / r) and, once it rolls, decelerates it by ROLLING c g / r. So r |omega| grows at 2.5 (mu_l g - c g / r)
until it reaches |v|, and the sphere rolls from then on. Any consistent units: m and s (`launch_spin`,
`Deanimator.motion`) or px and frames (`launch_deceleration`, pipeline.evidence).
"""

from __future__ import annotations

import numpy as np

from pipeline.physics import rolling_spin

ROLLING = 5.0 / 7.0  # a rolling solid sphere decelerates by ROLLING times its rolling friction's braking c g / r


def spun_up(elapsed, sliding: float, braking) -> np.ndarray:
    """r |omega| of a sphere that has slid for `elapsed` since its launch without spin (as long as it slides)."""
    return 2.5 * (sliding - np.asarray(braking)) * elapsed


def launch_spin(velocities: np.ndarray, radii: np.ndarray, elapsed: float, sliding: float,
                braking: np.ndarray | float = 0.0) -> np.ndarray:
    """(N, 3) the spin of spheres launched without spin `elapsed` seconds ago that have slid since, at their
    velocities (N, 3) m/s, with `braking` (N,) m/s^2: the rolling spin times min(1, spun_up / |v|) (c = 0.01,
    r = 0.07 m: 29% below the spin without c). (On val, spin from the true linear state at t+q, position error
    at step 20: mass 9.75 px with the rolling spin, 8.72 with this.)"""
    speed = np.linalg.norm(np.asarray(velocities)[:, :2], axis=1)
    share = np.minimum(1.0, spun_up(elapsed, sliding, braking) / np.maximum(speed, 1e-12))
    return rolling_spin(velocities, radii) * share[:, None]


def still_sliding(speed: np.ndarray, elapsed: float, sliding: float, braking) -> np.ndarray:
    """(N,) whether spheres at `speed` (N,) launched `elapsed` ago slide yet (their spin has not caught up)."""
    return spun_up(elapsed, sliding, braking) < speed


def _distances(v0: np.ndarray, times, slide: float, brake: np.ndarray, decel: np.ndarray, k: np.ndarray):
    """The distance at each of `times` of spheres launched at speed v0: they slide at `slide` until they roll at
    t = v0 / k, then decelerate by `decel` until they stop."""
    t_roll = v0 / np.maximum(k, 1e-12)
    v_roll = v0 - slide * t_roll
    x_roll = v0 * t_roll - slide * t_roll ** 2 / 2
    out = []
    for t in times:
        rolled = np.minimum(np.maximum(t - t_roll, 0.0), v_roll / np.maximum(decel, 1e-12))  # until it stops
        out.append(np.where(t <= t_roll, v0 * t - slide * t ** 2 / 2,
                            x_roll + v_roll * rolled - decel * rolled ** 2 / 2))
    return out


def _launch_fit(speed: np.ndarray, launched: float, slide: float, decel: np.ndarray):
    """The launch speed v0 (N, K) that gives the central difference `speed` (N,) of the last three centres of
    spheres launched without spin `launched` frames before the last centre, under each rolling deceleration
    `decel` (N, K); with the rate k that ends the slide (it rolls at t = v0 / k) and c g / r (px and frames).
    The distance over the two frames is linear in v0 where the sphere slides or rolls throughout them and
    quadratic where it starts rolling between them; it grows with v0, so one of the three solutions lies in its
    own range (a sphere that stops inside them: as if it rolled on, off by < 0.1 px)."""
    t0, t2 = launched - 2.0, launched
    d = 2 * np.broadcast_to(np.asarray(speed, dtype=float)[:, None], decel.shape)
    brake = 7.0 / 5.0 * decel  # c g / r: decel / ROLLING
    k = 3.5 * slide - 2.5 * brake  # it rolls at t = v0 / k (v0 - slide t = spun_up(t)), at the speed rho v0
    rho = 1 - slide / k
    sliding = (d + slide * (t2 ** 2 - t0 ** 2) / 2) / 2
    rolling = (d + decel * (t0 + t2)) / (2 * rho + 2 * decel / k)
    a, b = (slide - decel) / (2 * k ** 2), rho * t2 + decel * t2 / k - t0
    c = slide * t0 ** 2 / 2 - decel * t2 ** 2 / 2 - d
    between = (-b + np.sqrt(np.maximum(b ** 2 - 4 * a * c, 0.0))) / (2 * a)
    return np.where(sliding >= k * t2, sliding, np.where(rolling <= k * t0, rolling, between)), k, brake


def launch_deceleration(speed: np.ndarray, launched: float, slide: float, decel: np.ndarray) -> np.ndarray:
    """(N, K) the second difference along the motion (a deceleration) of the last three centres of spheres
    launched without spin `launched` frames before the last centre, whose central difference there has size
    `speed` (N,), under each rolling deceleration `decel` (N, K); px and frames (`_launch_fit`)."""
    v0, k, brake = _launch_fit(speed, launched, slide, decel)
    x0, x1, x2 = _distances(v0, (launched - 2.0, launched - 1.0, launched), slide, brake, decel, k)
    return -(x2 - 2 * x1 + x0)


def launch_speed(speed: np.ndarray, launched: float, slide: float, decel: np.ndarray):
    """For the spheres of `launch_deceleration` (the same arguments), each (N, K): the speed at the last centre,
    whether they slid after the first of the last three centres, and whether they roll at the last. Where they
    start rolling between those centres, the quadratic through them has no kink there and the launch has."""
    v0, k, _ = _launch_fit(speed, launched, slide, decel)
    t_roll = v0 / np.maximum(k, 1e-12)
    v_roll = v0 - slide * t_roll
    out = np.where(launched <= t_roll, v0 - slide * launched, v_roll - decel * (launched - t_roll))
    return np.maximum(out, 0.0), t_roll > launched - 2.0, t_roll < launched
