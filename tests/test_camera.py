"""The camera model: round trips, and agreement with what PyBullet's renderer draws."""

import numpy as np
import pytest

from pipeline.camera import Camera
from pipeline.generate import simulate


@pytest.fixture
def camera():
    return Camera.top_down(256, 256, 10.0)


def test_box_corners_are_the_image_borders(camera):
    corners = np.array([[-0.5, 0.5, 0.0], [0.5, -0.5, 0.0]])
    np.testing.assert_allclose(camera.project(corners), [[-0.5, -0.5], [255.5, 255.5]], atol=1e-9)
    # x right, y down: world +y is image up.
    up = camera.project(np.array([0.0, 0.1, 0.0])) - camera.project(np.zeros(3))
    assert up[0] == pytest.approx(0.0) and up[1] < 0


def test_project_backproject_round_trip(camera):
    rng = np.random.default_rng(0)
    pts = np.column_stack([rng.uniform(-0.5, 0.5, (100, 2)), rng.uniform(0.0, 0.1, 100)])
    np.testing.assert_allclose(camera.backproject(camera.project(pts), pts[:, 2]), pts, atol=1e-12)


def test_sphere_radius_round_trip(camera):
    r = np.array([0.04, 0.07, 0.09])
    px = camera.sphere_radius_px(r)
    assert np.all(px > r * camera.pixels_per_metre)  # closer than the floor, so larger
    np.testing.assert_allclose(camera.sphere_radius_m(px), r, rtol=1e-12)


def test_velocity_round_trip(camera):
    pos = np.array([[0.1, -0.2, 0.07], [-0.4, 0.4, 0.04]])
    vel = np.array([[1.5, -2.0, 0.0], [-0.3, 0.2, 0.0]])
    px = camera.project(pos)
    vpx = camera.velocity_to_pixels(pos, vel, 30)
    np.testing.assert_allclose(camera.velocity_to_world(px, vpx, pos[:, 2], 30), vel, atol=1e-12)
    # On the plane z = r the scale is f / (D - r) pixels per metre.
    np.testing.assert_allclose(vpx[0], np.array([1.5, 2.0]) * camera.K[0, 0] / (10.0 - 0.07) / 30)


def test_view_matrix_is_R_t_in_opengl_axes(camera):
    view = np.asarray(camera.view_matrix).reshape(4, 4).T
    X = np.array([0.3, -0.2, 0.05, 1.0])
    eye = view @ X
    np.testing.assert_allclose(eye[:3], np.diag([1, -1, -1]) @ (camera.R @ X[:3] + camera.t))
    assert eye[2] < 0  # OpenGL looks down -z


def test_json_round_trip(camera):
    assert Camera.from_json(camera.to_json()) == camera


@pytest.fixture(scope="module")
def rendered(request):
    """Three 256x256 simulations of the mass setting (all radii): masks vs true states."""
    from tests.conftest import composed
    params = composed(["profile=smoke", "camera.width=256", "camera.height=256"])
    return [simulate(params, "mass", "val", i) for i in range(3)]


def test_renderer_agrees_with_camera_model(rendered):
    centre_err, radius_err, occluded = [], [], 0
    for info, states, frames, masks in rendered:
        cam = Camera.from_json(info["camera"])
        radii = np.array([info[str(i)]["radius"] for i in range(info["num_balls"])])
        centres = cam.project(states[..., :3])  # (n, T, 2)
        radii_px = cam.sphere_radius_px(radii)
        for i, r in enumerate(radii):
            for j, mask in enumerate(masks):
                # A larger sphere touching a smaller one overhangs it (their centres are
                # 2 sqrt(r1 r2) < r1 + r2 apart): only unoccluded silhouettes are measured.
                gap = np.hypot(*(centres[:, j] - centres[i, j]).T) - radii_px - radii_px[i]
                if np.any(np.delete(gap, i) < 1.0):
                    occluded += 1
                    continue
                ys, xs = np.nonzero(mask == i + 1)
                uv = centres[i, j]
                centre_err.append(np.hypot(xs.mean() - uv[0], ys.mean() - uv[1]))
                radius_err.append(np.sqrt(len(xs) / np.pi) - cam.sphere_radius_px(r, states[i, j, 2]))
    centre_err, radius_err = np.array(centre_err), np.abs(radius_err)
    assert len(centre_err) + occluded == 3 * 3 * 60 and occluded < 0.1 * len(centre_err)
    assert centre_err.mean() <= 0.1, centre_err.mean()
    assert centre_err.max() <= 0.3, centre_err.max()
    assert radius_err.max() <= 0.3, radius_err.max()


def test_rendered_colour_is_the_sphere_colour(rendered):
    info, _, frames, masks = rendered[0]
    colour = np.asarray(info["0"]["color"]) * 255
    mean = frames[0][masks[0] == 1].mean(axis=0)
    assert np.abs(mean - colour).max() < 40  # shading, no shadows
