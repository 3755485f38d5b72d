"""The one camera model: every metre <-> pixel conversion in the project goes through here.

Pixel coordinates follow OpenCV: x right, y down, pixel centres at integers, so an
image of width W spans u in [-0.5, W - 0.5]. The camera is a pinhole looking straight
down (its image plane parallel to the floor: a top-down camera), at any height, with
any principal point and any turn about the vertical. World frame: x right, y up (on
the generator's image), z up from the floor.

    [u, v, 1]^T ~ K (R X + t)

Looking straight down, every sphere of radius r lies at the same depth D - r, so its
silhouette's size says its radius wherever it is. Off the optical axis the silhouette
of a sphere is an ellipse, not centred on the projected centre and larger than on the
axis; `sphere_from_silhouette` recovers the sphere from its outline under perspective.
A sphere's image circle (x, y, r) in this project is its projected centre and the
radius its silhouette has on the optical axis (`sphere_radius_px`).

The PyBullet matrices that render the image are built from the same K, with the
frustum shifted by the half-pixel offset that TinyRenderer's raster grid has
(measured: without it the rendered sphere centroids sit +0.5 px in u and -0.5 px
in v from the projected centres; tests/test_camera.py keeps the agreement).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

NADIR = np.array([0.0, 0.0, -1.0])  # the optical axis of a top-down camera, in the world frame


def _tuple(a) -> tuple:
    return tuple(tuple(float(x) for x in row) for row in np.asarray(a, dtype=float).reshape(3, -1))


@dataclass(frozen=True)
class Camera:
    width: int
    height: int
    intrinsics: tuple      # K (3 x 3)
    rotation: tuple        # R (3 x 3), world -> camera
    translation: tuple     # t (3,)
    box_size: float = 1.0  # the box the default clip planes enclose
    near: float = 0.0      # clip planes; 0 -> derived from the camera height
    far: float = 0.0

    def __post_init__(self):
        R, K = self.R, self.K
        if not np.allclose(R @ R.T, np.eye(3), atol=1e-6) or np.linalg.det(R) < 0:
            raise ValueError("camera R: not a rotation")
        tilt = np.degrees(np.arccos(np.clip(R[2] @ NADIR, -1.0, 1.0)))
        if tilt > 0.05:
            raise ValueError(f"camera R: the optical axis is {tilt:.2f} deg off vertical; only top-down cameras "
                             "(image plane parallel to the floor) are supported")
        if not abs(K[0, 0] - K[1, 1]) <= 1e-6 * K[0, 0] or K[0, 1] or K[2].tolist() != [0.0, 0.0, 1.0]:
            raise ValueError("camera K: needs square pixels (fx = fy), no skew, last row 0 0 1")
        if self.distance <= 0:
            raise ValueError(f"camera t: the camera must be above the floor, not {self.distance} m above it")

    @classmethod
    def top_down(cls, width: int, height: int, distance: float, view: float = 1.0, box_size: float | None = None):
        """Straight above the box centre at `distance` metres, the image width spanning `view` metres of
        floor (view = box_size: the image borders are the walls at floor level)."""
        fx = width * distance / view
        fy = height * distance / view
        K = [[fx, 0.0, (width - 1) / 2.0], [0.0, fy, (height - 1) / 2.0], [0.0, 0.0, 1.0]]
        return cls(int(width), int(height), _tuple(K), _tuple(np.diag([1.0, -1.0, -1.0])),
                   (0.0, 0.0, float(distance)), float(view if box_size is None else box_size))

    @classmethod
    def from_params(cls, camera: dict, world: dict) -> "Camera":
        """conf/camera: `view` (metres of floor across the image; null: the box, its walls on the borders)."""
        box = float(world["box_size"])
        view = camera.get("view")
        return cls.top_down(int(camera["width"]), int(camera["height"]), float(camera["distance"]),
                            box if view is None else float(view), box)

    # --- the pinhole model -------------------------------------------------
    @property
    def K(self) -> np.ndarray:
        return np.array(self.intrinsics)

    @property
    def R(self) -> np.ndarray:
        return np.array(self.rotation)

    @property
    def t(self) -> np.ndarray:
        return np.array(self.translation).reshape(3)

    @property
    def distance(self) -> float:
        """Height of the camera above the floor (m): R's last row is (0, 0, -1), so it is t_z."""
        return float(self.translation[2])

    @property
    def pixels_per_metre(self) -> float:
        """Scale at floor level."""
        return self.K[0, 0] / self.distance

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
        """An info.json camera block or a user's camera file: the OpenCV model (K, R, t) or, without K,
        PyBullet's view_matrix and projection_matrix. Raises ValueError (or KeyError) naming what is wrong."""
        width, height = int(block["width"]), int(block["height"])
        box = float(block.get("box_size", 1.0))
        if "K" in block:
            K, R = np.asarray(block["K"], dtype=float), np.asarray(block["R"], dtype=float)
            t = np.asarray(block["t"], dtype=float).reshape(3)
            near, far = 0.0, 0.0
        else:
            K, R, t, near, far = _from_opengl(width, height, block["view_matrix"], block["projection_matrix"])
        if K.shape != (3, 3) or R.shape != (3, 3):
            raise ValueError("camera K and R: must be 3 x 3")
        return cls(width, height, _tuple(K), _tuple(R), tuple(float(x) for x in t), box, near, far)

    # --- a sphere from its outline ----------------------------------------
    def rays(self, pixels: np.ndarray) -> np.ndarray:
        """Unit world directions (..., 3) of the rays through pixels (..., 2)."""
        pixels = np.asarray(pixels, dtype=float)
        d = np.concatenate([pixels, np.ones(pixels.shape[:-1] + (1,))], axis=-1) @ np.linalg.inv(self.K).T @ self.R
        return d / np.linalg.norm(d, axis=-1, keepdims=True)

    @property
    def wide(self) -> bool:
        """Whether perspective shows: a silhouette in the image's corners is over 0.1% larger than on the axis
        (the generator's camera at 100 m: 0.005%; 2 m up over a 1.25 m view: 19%)."""
        K = self.K
        corner = np.hypot(max(K[0, 2] + 0.5, self.width - 0.5 - K[0, 2]), max(K[1, 2] + 0.5, self.height - 0.5 - K[1, 2]))
        return bool((corner / K[0, 0]) ** 2 > 1e-3)

    @property
    def centre(self) -> np.ndarray:
        """The camera's optical centre in the world: -R^T t."""
        return -self.R.T @ self.t

    def sphere_from_silhouette(self, boundary: np.ndarray, circle) -> tuple[np.ndarray, float]:
        """The sphere resting on the floor (centre (x, y, r)) whose silhouette passes through the boundary
        points (N, 2), from the image circle (x, y, r) fitted to them: (world centre (3,), radius).

        Every ray through the silhouette grazes the sphere: its angle to the ray through the centre is
        asin(r / |C - O|). Gauss-Newton on those angles over (x, y, r); the circle is exact on the optical
        axis and the start elsewhere (off the axis the outline is an ellipse, larger and shifted outwards).
        """
        rays, origin = self.rays(boundary), self.centre
        r = float(self.sphere_radius_m(circle[2]))
        p = np.array([*self.sphere_centre(np.asarray(circle[:2], dtype=float), r)[:2], r])

        def residual(p):
            v = np.array([p[0], p[1], p[2]]) - origin
            dist = np.linalg.norm(v)
            return np.arccos(np.clip(rays @ (v / dist), -1.0, 1.0)) - np.arcsin(p[2] / dist)

        for _ in range(8):
            res, h = residual(p), 1e-7
            J = np.stack([(residual(p + h * e) - res) / h for e in np.eye(3)], axis=1)
            step = np.linalg.lstsq(J, -res, rcond=None)[0]
            p = p + step
            if np.abs(step).max() < 1e-9:
                break
        return np.array([p[0], p[1], p[2]]), float(p[2])


def _from_opengl(width: int, height: int, view, projection):
    """PyBullet's column-major view and projection matrices -> K, R, t, near, far (the inverse of
    Camera.view_matrix and Camera.projection_matrix, TinyRenderer's half-pixel offset included)."""
    V = np.asarray(view, dtype=float).reshape(4, 4).T
    P = np.asarray(projection, dtype=float).reshape(4, 4).T
    if V.shape != (4, 4) or P.shape != (4, 4) or P[3, 2] != -1.0:
        raise ValueError("camera projection_matrix: not a perspective projection (16 floats, column-major)")
    flip = np.diag([1.0, -1.0, -1.0])
    R, t = flip @ V[:3, :3], flip @ V[:3, 3]
    fx, fy = P[0, 0] * width / 2.0, P[1, 1] * height / 2.0
    cx = (width - 1) / 2.0 - (P[0, 2] - 1.0 / width) * width / 2.0
    cy = (height - 1) / 2.0 + (P[1, 2] - 1.0 / height) * height / 2.0
    a, b = P[2, 2], P[2, 3]  # -(f + n) / (f - n), -2 f n / (f - n)
    near, far = b / (a - 1.0), b / (a + 1.0)
    return np.array([[fx, 0.0, cx], [0.0, fy, cy], [0.0, 0.0, 1.0]]), R, t, near, far
