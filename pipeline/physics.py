"""The one physics-world builder: box, spheres with their dynamics, state reset, stepping, rendering.

The generator and the predictor both build their worlds here, so a rollout from the
true state follows the generated trajectory.

Bullet combines the two bodies' coefficients at a contact: rolling and spinning
friction as a.rolling * b.lateral + a.lateral * b.rolling, lateral friction and
restitution as products. The floor and walls therefore get lateral friction 1 and
rolling/spinning friction 0, and the walls restitution 1, so that each sphere's
own coefficients are the effective ones against the box (the floor's restitution
is 0: spheres rest on it). Bullet's default damping (0.04) is switched off.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from functools import lru_cache

import cv2
import numpy as np


def _import_pybullet():
    """pybullet prints its build time on stderr when imported; keep stderr for our one error line."""
    saved, devnull = os.dup(2), os.open(os.devnull, os.O_WRONLY)
    os.dup2(devnull, 2)
    try:
        import pybullet
    finally:
        os.dup2(saved, 2)
        os.close(saved)
        os.close(devnull)
    return pybullet


p = _import_pybullet()

from pipeline.camera import Camera
from pipeline.config import FLOORS, WALLS

STATE_COLUMNS = [
    "pose_x", "pose_y", "pose_z",
    "orn_x", "orn_y", "orn_z", "orn_w",
    "vel_lin_x", "vel_lin_y", "vel_lin_z",
    "vel_ang_x", "vel_ang_y", "vel_ang_z",
]


@dataclass(frozen=True)
class Ball:
    label: int
    color: tuple[float, float, float]
    radius: float
    mass: float
    rolling_friction: float
    lateral_friction: float
    spinning_friction: float
    restitution: float

    def to_json(self) -> dict:
        return {
            "label": self.label,
            "color": list(self.color),
            "radius": self.radius,
            "mass": self.mass,
            "rolling_friction": self.rolling_friction,
            "lateral_friction": self.lateral_friction,
            "spinning_friction": self.spinning_friction,
            "restitution": self.restitution,
        }

    @classmethod
    def from_json(cls, d: dict) -> "Ball":
        return cls(
            label=int(d["label"]),
            color=tuple(float(c) for c in d["color"]),
            radius=float(d["radius"]),
            mass=float(d["mass"]),
            rolling_friction=float(d["rolling_friction"]),
            lateral_friction=float(d["lateral_friction"]),
            spinning_friction=float(d["spinning_friction"]),
            restitution=float(d["restitution"]),
        )


def rolling_spin(velocity: np.ndarray, radius: np.ndarray | float) -> np.ndarray:
    """Angular velocity of rolling without slipping on the floor: omega = z x v / r."""
    velocity = np.asarray(velocity, dtype=float)
    radius = np.asarray(radius, dtype=float)
    return np.stack(
        [-velocity[..., 1] / radius, velocity[..., 0] / radius, np.zeros(velocity.shape[:-1])], axis=-1
    )


@lru_cache(maxsize=8)
def _unit_sphere(segments: int) -> tuple[np.ndarray, list]:
    """A unit UV sphere: vertices (V, 3) and triangle indices, built once per segment count."""
    rings = max(segments // 2, 2)
    theta = np.pi * np.arange(rings + 1) / rings
    phi = 2.0 * np.pi * np.arange(segments) / segments
    t, f = np.meshgrid(theta, phi, indexing="ij")
    vertices = np.stack([np.sin(t) * np.cos(f), np.sin(t) * np.sin(f), np.cos(t)], axis=-1).reshape(-1, 3)
    i, j = np.meshgrid(np.arange(rings), np.arange(segments), indexing="ij")
    a, b = i * segments + j, i * segments + (j + 1) % segments
    c, d = a + segments, b + segments
    indices = np.stack([a, c, b, b, c, d], axis=-1).reshape(-1).tolist()
    return vertices, indices


def _sphere_mesh(radius: float, segments: int) -> tuple[list, list]:
    """A UV sphere: PyBullet's built-in sphere is so coarse that its silhouette is ~4% small."""
    vertices, indices = _unit_sphere(segments)
    return (radius * vertices).tolist(), indices


CHECKER_TILE = 0.125            # metres: a square of the checker floor


def _checker_floor(client: int, extent: float) -> None:
    """A textured quad at floor level (pybullet_data's checker_blue.png, 2 x 2 squares, tiled by its UVs)."""
    import pybullet_data

    tex = p.loadTexture(os.path.join(pybullet_data.getDataPath(), "checker_blue.png"), physicsClientId=client)
    n = extent / CHECKER_TILE  # the png's repeats across the quad (2 squares each, 2 extent wide)
    quad = [[-extent, -extent, 0.0], [extent, -extent, 0.0], [extent, extent, 0.0], [-extent, extent, 0.0]]
    vis = p.createVisualShape(p.GEOM_MESH, vertices=quad, indices=[0, 1, 2, 0, 2, 3],
                              uvs=[[0, 0], [n, 0], [n, n], [0, n]], normals=[[0, 0, 1]] * 4, physicsClientId=client)
    body = p.createMultiBody(0, -1, vis, [0, 0, 0], physicsClientId=client)
    p.changeVisualShape(body, -1, textureUniqueId=tex, physicsClientId=client)


_IDLE_CLIENTS: dict[bool, list[int]] = {True: [], False: []}  # closed worlds' DIRECT clients, by rendered or not


def _client(rendered: bool) -> int:
    """A DIRECT physics client: connecting costs ~25 ms, resetting a closed world's ~2 ms. One that is never
    rendered has no renderer plugin: with it, every body costs ~0.5 ms (the plugin builds a visual mesh from
    its collision shape, a convex hull) against ~0.16 ms; the dynamics are the same bits."""
    idle = _IDLE_CLIENTS[rendered]
    while idle:
        c = idle.pop()
        if p.isConnected(c):
            p.resetSimulation(physicsClientId=c)
            return c
    c = p.connect(p.DIRECT)
    plugin = -1 if rendered else p.loadPlugin("tinyRendererPlugin", physicsClientId=c)  # built in: its id
    if plugin >= 0:
        p.unloadPlugin(plugin, physicsClientId=c)
    return c


class World:
    """A PyBullet world of its own (DIRECT client): deterministic regardless of what else runs."""

    def __init__(self, world: dict, camera: Camera, balls: list[Ball], fps: int, sphere_segments: int = 32,
                 floor: str = "plain", walls: str = "hidden", apart: bool = False):
        """apart: the spheres meet the floor and walls but pass through each other (hypotheses of one sphere
        played side by side, `Deanimator.fit_bounces`)."""
        self.camera = camera
        self.balls = list(balls)
        self.fps = int(fps)
        self.substeps = int(world["physics_hz"]) // self.fps
        self.rendered = bool(sphere_segments)
        self.client = _client(self.rendered)
        c = self.client
        p.setGravity(0, 0, -float(world["gravity"]), physicsClientId=c)
        p.setTimeStep(1.0 / float(world["physics_hz"]), physicsClientId=c)
        p.setPhysicsEngineParameter(deterministicOverlappingPairs=1, physicsClientId=c)

        half = float(world["box_size"]) / 2.0
        wall_h = float(world["wall_height"])
        thick = 0.05
        # By default the floor and walls are invisible (alpha 0): the camera sees only the
        # spheres on the renderer's white background. A drawn floor costs TinyRenderer ~10 ms
        # a frame against ~1.5 ms for the spheres, and a body without a visual shape is
        # drawn from its collision shape, hence the transparent visual. `floor: checker` and
        # `walls: shown` draw them (footage that is not ours: pipeline.footage).
        if floor not in FLOORS or walls not in WALLS:
            raise ValueError(f"camera.floor / camera.walls: expected one of {FLOORS} / {WALLS}, got {floor!r} / {walls!r}")
        parts = [([half + thick, half + thick, thick], [0, 0, -thick], 0.0, (1, 1, 1, 0))]
        wall_rgba = (0.55, 0.55, 0.55, 1) if walls == "shown" else (1, 1, 1, 0)
        for sx, sy in ((1, 0), (-1, 0), (0, 1), (0, -1)):
            ext = [thick, half + 2 * thick, wall_h / 2] if sx else [half + 2 * thick, thick, wall_h / 2]
            parts.append((ext, [sx * (half + thick), sy * (half + thick), wall_h / 2], 1.0, wall_rgba))
        for ext, pos, restitution, rgba in parts:
            shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=ext, physicsClientId=c)
            hidden = (p.createVisualShape(p.GEOM_BOX, halfExtents=ext, rgbaColor=list(rgba), physicsClientId=c)
                      if self.rendered else -1)
            body = p.createMultiBody(0, shape, hidden, pos, physicsClientId=c)
            p.changeDynamics(
                body, -1, lateralFriction=1.0, rollingFriction=0.0, spinningFriction=0.0,
                restitution=restitution, physicsClientId=c,
            )

        if floor == "checker" and self.rendered:
            _checker_floor(c, half + 2 * thick)

        self.ids = []
        for ball in self.balls:
            col = p.createCollisionShape(p.GEOM_SPHERE, radius=ball.radius, physicsClientId=c)
            vis = -1  # sphere_segments 0: a world that is only simulated, never rendered (no meshes to build)
            if sphere_segments:
                verts, idx = _sphere_mesh(ball.radius, sphere_segments)
                vis = p.createVisualShape(
                    p.GEOM_MESH, vertices=verts, indices=idx, rgbaColor=[*ball.color, 1.0], physicsClientId=c
                )
            body = p.createMultiBody(ball.mass, col, vis, [0, 0, ball.radius], physicsClientId=c)
            p.changeDynamics(
                body, -1,
                lateralFriction=ball.lateral_friction,
                rollingFriction=ball.rolling_friction,
                spinningFriction=ball.spinning_friction,
                restitution=ball.restitution,
                linearDamping=0.0,
                angularDamping=0.0,
                physicsClientId=c,
            )
            if apart:  # Bullet's static bodies are group 2: the spheres (group 1) collide with them alone
                p.setCollisionFilterGroupMask(body, -1, 1, 2, physicsClientId=c)
            self.ids.append(body)
        self._mask_lut = np.zeros(p.getNumBodies(physicsClientId=c) + 1, dtype=np.uint8)  # body id + 1 -> 0 or i + 1
        self._mask_lut[np.asarray(self.ids, dtype=np.int64) + 1] = np.arange(1, len(self.ids) + 1)

    def reset(self, positions, velocities, angular_velocities=None, orientations=None) -> None:
        """Place every sphere: positions (n, 3), linear (n, 3) and angular (n, 3) velocities."""
        n = len(self.ids)
        positions = np.asarray(positions, dtype=float).reshape(n, 3)
        velocities = np.asarray(velocities, dtype=float).reshape(n, 3)
        spins = np.zeros((n, 3)) if angular_velocities is None else np.asarray(angular_velocities, dtype=float).reshape(n, 3)
        orns = np.tile([0.0, 0.0, 0.0, 1.0], (n, 1)) if orientations is None else np.asarray(orientations, dtype=float)
        for body, pos, orn, vel, spin in zip(self.ids, positions, orns, velocities, spins):
            p.resetBasePositionAndOrientation(body, pos.tolist(), orn.tolist(), physicsClientId=self.client)
            p.resetBaseVelocity(body, vel.tolist(), spin.tolist(), physicsClientId=self.client)

    def state(self) -> np.ndarray:
        """(n, 13): position, orientation quaternion (x, y, z, w), linear, angular velocity."""
        rows = []
        for body in self.ids:
            pos, orn = p.getBasePositionAndOrientation(body, physicsClientId=self.client)
            lin, ang = p.getBaseVelocity(body, physicsClientId=self.client)
            rows.append([*pos, *orn, *lin, *ang])
        return np.asarray(rows, dtype=float)

    def step_frame(self) -> None:
        """Advance one video frame (physics_hz / fps substeps)."""
        for _ in range(self.substeps):
            p.stepSimulation(physicsClientId=self.client)

    def render(self) -> tuple[np.ndarray, np.ndarray]:
        """RGB (H, W, 3) uint8 and instance mask (H, W) uint8: 0 background, i + 1 for ball i."""
        if not self.rendered:
            raise ValueError("World(sphere_segments=0) simulates only; it has no sphere meshes to render")
        cam = self.camera
        _, _, rgba, _, seg = p.getCameraImage(
            cam.width, cam.height, cam.view_matrix, cam.projection_matrix,
            renderer=p.ER_TINY_RENDERER, shadow=0, lightDirection=[0.4, 0.6, 1.0],
            physicsClientId=self.client,
        )
        rgb = cv2.cvtColor(np.asarray(rgba, dtype=np.uint8).reshape(cam.height, cam.width, 4), cv2.COLOR_RGBA2RGB)
        # Segmentation holds body ids (-1 background): a lookup table maps them to i + 1.
        return rgb, self._mask_lut[np.asarray(seg, dtype=np.int64).reshape(cam.height, cam.width) + 1]

    def close(self) -> None:
        if self.client is not None:
            _IDLE_CLIENTS[self.rendered].append(self.client)
            self.client = None

    def __enter__(self) -> "World":
        return self

    def __exit__(self, *exc) -> None:
        self.close()
