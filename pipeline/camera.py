"""The one camera model: every metre <-> pixel conversion in the project goes through here.

Pixel coordinates follow OpenCV: x right, y down, pixel centres at integers, so an
image of width W spans u in [-0.5, W - 0.5]. The camera is a pinhole straight above
the box centre looking down; the image borders are the box walls at floor level.
World frame: x right, y up (on the image), z up from the floor.

    [u, v, 1]^T ~ K (R X + t)

The PyBullet matrices that render the image are built from the same K, with the
frustum shifted by the half-pixel offset that TinyRenderer's raster grid has
(measured: without it the rendered sphere centroids sit +0.5 px in u and -0.5 px
in v from the projected centres; tests/test_camera.py keeps the agreement).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    distance: float  # camera height above the floor (m)
    box_size: float = 1.0
    near: float = 0.0  # clip planes; 0 -> derived from distance
    far: float = 0.0

    @classmethod
    def from_params(cls, camera: dict, world: dict) -> "Camera":
        return cls(
            width=int(camera["width"]),
            height=int(camera["height"]),
            distance=float(camera["distance"]),
            box_size=float(world["box_size"]),
        )

    # --- the pinhole model -------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        fx = self.width * self.distance / self.box_size
        fy = self.height * self.distance / self.box_size
        return np.array(
            [[fx, 0.0, (self.width - 1) / 2.0], [0.0, fy, (self.height - 1) / 2.0], [0.0, 0.0, 1.0]]
        )

    @property
    def R(self) -> np.ndarray:
        return np.diag([1.0, -1.0, -1.0])

    @property
    def t(self) -> np.ndarray:
        return np.array([0.0, 0.0, self.distance])

    @property
    def pixels_per_metre(self) -> float:
        """Scale at floor level (the box spans the image)."""
        return self.width / self.box_size

    def project(self, points: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> pixel coordinates (..., 2)."""
        points = np.asarray(points, dtype=float)
        cam = points @ self.R.T + self.t
        uvw = cam @ self.K.T
        return uvw[..., :2] / uvw[..., 2:3]

    def backproject(self, pixels: np.ndarray, z: np.ndarray | float) -> np.ndarray:
        """Pixels (..., 2) -> world points (..., 3) on the horizontal plane(s) at height z."""
        pixels = np.asarray(pixels, dtype=float)
        z = np.broadcast_to(np.asarray(z, dtype=float), pixels.shape[:-1])
        ones = np.ones(pixels.shape[:-1] + (1,))
        rays = np.concatenate([pixels, ones], axis=-1) @ np.linalg.inv(self.K).T
        # Camera-frame depth of the plane z: Z_c = R[2] . X + t[2] with X_z = z.
        depth = self.t[2] + self.R[2, 2] * z
        cam = rays * depth[..., None]
        return (cam - self.t) @ self.R  # R is orthonormal: R^T (X_c - t)

    # --- spheres of known radius ------------------------------------------
    def sphere_radius_px(self, radius: np.ndarray | float, z: np.ndarray | float | None = None) -> np.ndarray:
        """Image radius of a sphere of world radius r whose centre is at height z (default r).

        The silhouette of a sphere at depth Z subtends asin(r / Z): its image radius
        on the optical axis is f r / sqrt(Z^2 - r^2).
        """
        radius = np.asarray(radius, dtype=float)
        z = radius if z is None else np.asarray(z, dtype=float)
        depth = self.t[2] + self.R[2, 2] * z
        return self.K[0, 0] * radius / np.sqrt(depth**2 - radius**2)

    def sphere_radius_m(self, radius_px: np.ndarray | float) -> np.ndarray:
        """Inverse of sphere_radius_px for a sphere resting on the floor (centre at z = r)."""
        rho = np.asarray(radius_px, dtype=float) / self.K[0, 0]
        # rho = r / sqrt((D - r)^2 - r^2) = r / sqrt(D^2 - 2 D r)  ->  r^2 + 2 D rho^2 r - rho^2 D^2 = 0
        d = self.distance
        return -d * rho**2 + np.sqrt((d * rho**2) ** 2 + (rho * d) ** 2)

    def sphere_centre(self, pixels: np.ndarray, radius: np.ndarray | float) -> np.ndarray:
        """Pixel centre of a sphere of known radius resting on the floor -> world centre (z = r)."""
        return self.backproject(pixels, radius)

    def velocity_to_pixels(self, position: np.ndarray, velocity: np.ndarray, fps: float) -> np.ndarray:
        """World velocity (m/s) at a world position -> image velocity (pixels per frame).

        Motion parallel to the image plane projects linearly, so the difference of
        the projected end points of one frame's displacement is exact.
        """
        position = np.asarray(position, dtype=float)
        return self.project(position + np.asarray(velocity, dtype=float) / fps) - self.project(position)

    def velocity_to_world(self, pixels: np.ndarray, velocity_px: np.ndarray, z: np.ndarray | float, fps: float) -> np.ndarray:
        """Image velocity (pixels per frame) of a point at height z -> world velocity (m/s), v_z = 0."""
        pixels = np.asarray(pixels, dtype=float)
        a = self.backproject(pixels, z)
        b = self.backproject(pixels + np.asarray(velocity_px, dtype=float), z)
        return (b - a) * fps

    # --- the renderer's matrices ------------------------------------------
    @property
    def clip(self) -> tuple[float, float]:
        near = self.near or self.distance - self.box_size
        far = self.far or self.distance + self.box_size
        return near, far

    @property
    def view_matrix(self) -> list[float]:
        """OpenGL view matrix (column-major, 16 floats): world -> eye, eye looks down -z.

        OpenCV's camera frame has y down and z forward; OpenGL's eye frame has y up
        and z backward: eye = diag(1, -1, -1) (R X + t).
        """
        flip = np.diag([1.0, -1.0, -1.0])
        m = np.eye(4)
        m[:3, :3] = flip @ self.R
        m[:3, 3] = flip @ self.t
        return m.T.reshape(-1).tolist()

    @property
    def projection_matrix(self) -> list[float]:
        """OpenGL projection (column-major, 16 floats) equivalent to K on TinyRenderer's grid."""
        near, far = self.clip
        k = self.K
        w, h = self.width, self.height
        m = np.zeros((4, 4))
        m[0, 0] = 2.0 * k[0, 0] / w
        m[1, 1] = 2.0 * k[1, 1] / h
        # Principal point offset from the image centre, in NDC, plus the measured
        # half-pixel offset of TinyRenderer's grid (+0.5 px in u, -0.5 px in v).
        m[0, 2] = -(2.0 * (k[0, 2] - (w - 1) / 2.0) / w) + 1.0 / w
        m[1, 2] = (2.0 * (k[1, 2] - (h - 1) / 2.0) / h) + 1.0 / h
        m[2, 2] = -(far + near) / (far - near)
        m[2, 3] = -2.0 * far * near / (far - near)
        m[3, 2] = -1.0
        return m.T.reshape(-1).tolist()

    def to_json(self) -> dict:
        return {
            "model": "opencv_pinhole",
            "K": self.K.tolist(),
            "R": self.R.tolist(),
            "t": self.t.tolist(),
            "width": self.width,
            "height": self.height,
            "distance": self.distance,
            "box_size": self.box_size,
            "view_matrix": self.view_matrix,
            "projection_matrix": self.projection_matrix,
        }

    @classmethod
    def from_json(cls, block: dict) -> "Camera":
        cam = cls(
            width=int(block["width"]),
            height=int(block["height"]),
            distance=float(block["distance"]),
            box_size=float(block["box_size"]),
        )
        if not np.allclose(cam.K, np.asarray(block["K"], dtype=float)):
            raise ValueError("camera block: K does not match the top-down model of width/height/distance")
        return cam
