"""The software rasterizer and camera: exact coverage, depth, z-buffer, interpolation."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from worker.render import (
    Camera,
    interpolate_vertex,
    intrinsics,
    look_at,
    look_at_camera,
    rasterize,
    sample_bilinear,
    shade_texture,
    silhouette,
)


def _screen_camera(width: int = 20, height: int = 20, f: float = 10.0) -> Camera:
    """Identity pose, focal f, principal point (0, 0): a point (x, y, z) lands on
    pixel (f x / z, f y / z)."""
    K = np.array([[f, 0, 0], [0, f, 0], [0, 0, 1.0]])
    return Camera(K, np.eye(3), np.zeros(3), width, height)


def _at_pixels(px: np.ndarray, z: float, f: float = 10.0) -> np.ndarray:
    """World points at depth z that project onto pixel coordinates px (N, 2)."""
    px = np.asarray(px, dtype=np.float64)
    return np.column_stack([px * z / f, np.full(len(px), z)])


def test_triangle_coverage_and_depth_are_exact():
    cam = _screen_camera()
    v = _at_pixels([[1.5, 1.5], [10.0, 1.5], [1.5, 10.0]], z=2.0)
    fr = rasterize(v, [[0, 1, 2]], cam)
    cols, rows = np.meshgrid(np.arange(20), np.arange(20))
    expected = (cols >= 2) & (rows >= 2) & (cols + rows <= 11)
    assert expected.sum() == 36
    np.testing.assert_array_equal(silhouette(fr), expected)
    np.testing.assert_allclose(fr.depth[expected], 2.0, rtol=1e-6)
    assert np.all(np.isinf(fr.depth[~expected]))
    assert np.all(fr.face_id[expected] == 0) and np.all(fr.face_id[~expected] == -1)
    np.testing.assert_allclose(fr.bary[expected].sum(-1), 1.0, atol=1e-6)


@pytest.mark.parametrize("flip", [False, True])
def test_shared_edge_through_pixel_centres_is_covered_exactly_once(flip):
    cam = _screen_camera()
    # square [2, 8] x [2, 8] in pixels, split along the diagonal through pixel centres
    v = _at_pixels([[2, 2], [8, 2], [8, 8], [2, 8]], z=3.0)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    if flip:
        faces = faces[:, ::-1]
    a = rasterize(v, faces[:1], cam).mask
    b = rasterize(v, faces[1:], cam).mask
    both = rasterize(v, faces, cam).mask
    assert not np.any(a & b)
    np.testing.assert_array_equal(a | b, both)
    # the union is the square with a top-left style rule: one of each pair of opposite
    # boundary lines is included, so the count is 6 x 6
    assert both.sum() == 36
    diag = np.arange(2, 9)
    assert np.all(both[diag[:-1] + 0, diag[:-1]] | both[diag[1:], diag[1:]])


def test_cube_front_face_wins_the_z_buffer():
    W = H = 100
    K = intrinsics(W, H, focal=90.0)
    cam = Camera(K, np.eye(3), np.zeros(3), W, H)
    box = trimesh.creation.box(extents=(1.0, 1.0, 1.0))
    v = np.asarray(box.vertices) + [0.0, 0.0, 5.0]
    f = np.asarray(box.faces)
    fr = rasterize(v, f, cam)
    # front face z = 4.5: half size 90 * 0.5 / 4.5 = 10 px around 49.5 -> columns 40..59
    expected = np.zeros((H, W), bool)
    expected[40:60, 40:60] = True
    np.testing.assert_array_equal(fr.mask, expected)
    np.testing.assert_allclose(fr.depth[expected], 4.5, rtol=1e-6)
    centre = v[f].mean(1)
    assert np.all(np.isclose(centre[fr.face_id[expected]][:, 2], 4.5))
    # the box is wound outwards: culling back faces keeps exactly the same image
    culled = rasterize(v, f, cam, cull_backfaces=True)
    np.testing.assert_array_equal(culled.face_id, fr.face_id)
    # culling with the faces flipped leaves only the inside of the far faces
    inside = rasterize(v, f[:, ::-1], cam, cull_backfaces=True)
    assert inside.mask.sum() > 0
    assert np.all(inside.depth[inside.mask] > 4.5 + 1e-6)


@pytest.mark.parametrize("order", [(0, 1), (1, 0)])
def test_z_buffer_picks_the_nearer_triangle_in_any_order(order):
    cam = _screen_camera()
    near = _at_pixels([[0, 0], [15, 0], [0, 15]], z=2.0)
    far = _at_pixels([[3, 3], [19, 3], [3, 19]], z=4.0)
    tris = [near, far]
    v = np.concatenate([tris[order[0]], tris[order[1]]])
    fr = rasterize(v, [[0, 1, 2], [3, 4, 5]], cam)
    near_id = order.index(0)
    assert fr.face_id[4, 4] == near_id and fr.depth[4, 4] == pytest.approx(2.0)
    assert fr.face_id[16, 4] == 1 - near_id and fr.depth[16, 4] == pytest.approx(4.0)


def test_barycentrics_are_perspective_correct():
    cam = look_at_camera([0.4, -2.0, 0.3], [0.0, 0.0, 0.0], 64, 48, fov_y_deg=50)
    v = np.array([[-0.6, -0.3, -0.5], [0.7, 0.5, -0.4], [0.1, 0.2, 0.8]])
    fr = rasterize(v, [[0, 1, 2]], cam)
    m = fr.mask
    assert m.sum() > 300
    pts = interpolate_vertex(fr, [[0, 1, 2]], v)[m]
    rows, cols = np.nonzero(m)
    back = cam.unproject(np.column_stack([cols, rows]), fr.depth[m])
    np.testing.assert_allclose(pts, back, atol=2e-6)
    # the interpolated point lies on the pixel's ray: it projects back onto the pixel centre
    pix, _ = cam.project(pts)
    np.testing.assert_allclose(pix, np.column_stack([cols, rows]), atol=1e-3)


def test_projection_round_trip_and_look_at():
    rng = np.random.default_rng(0)
    cam = look_at_camera([1.0, -3.0, 1.4], [0.0, 0.0, 0.9], 320, 240, fov_y_deg=45)
    pts = rng.uniform(-0.5, 0.5, (100, 3)) + [0, 0, 0.9]
    pix, depth = cam.project(pts)
    np.testing.assert_allclose(cam.unproject(pix, depth), pts, atol=1e-12)
    target, _ = cam.project(np.array([0.0, 0.0, 0.9]))
    np.testing.assert_allclose(target, [159.5, 119.5], atol=1e-9)
    above, _ = cam.project(np.array([0.0, 0.0, 1.2]))
    assert above[1] < target[1]  # world up appears up in the image (smaller row)
    np.testing.assert_allclose(cam.center, [1.0, -3.0, 1.4], atol=1e-12)
    R, _ = look_at([0, -3, 1], [0, 0, 1])
    np.testing.assert_allclose(R @ R.T, np.eye(3), atol=1e-12)
    assert np.linalg.det(R) == pytest.approx(1.0)
    again = Camera.from_dict(cam.to_dict("x"))
    np.testing.assert_allclose(again.project(pts)[0], pix)


def test_scaled_camera_keeps_pixel_centres():
    cam = look_at_camera([0.0, -3.0, 1.0], [0.0, 0.0, 1.0], 64, 48)
    p = np.array([[0.1, 0.0, 1.2]])
    u1, _ = cam.project(p)
    u2, _ = cam.scaled(2.0).project(p)
    np.testing.assert_allclose(u2, 2.0 * (u1 + 0.5) - 0.5, atol=1e-9)


def test_bilinear_texture_sampling_and_textured_quad():
    tex = np.tile(np.arange(8, dtype=np.float32)[None, :, None], (4, 1, 3))  # value = column
    uv = np.array([[(2 + 0.5) / 8, 0.5], [(3.25 + 0.5) / 8, 0.3], [0.0, 0.5]])
    out = sample_bilinear(tex, uv)
    np.testing.assert_allclose(out[:, 0], [2.0, 3.25, 0.0], atol=1e-5)
    # quad facing the camera, UV u along x: image colour grows left to right
    cam = _screen_camera(40, 40, f=20.0)
    v = _at_pixels([[4, 4], [36, 4], [36, 36], [4, 36]], z=1.0, f=20.0)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    uvv = np.array([[0, 1], [1, 1], [1, 0], [0, 0]], dtype=np.float64)
    img = shade_texture(rasterize(v, faces, cam), uvv[faces], tex)
    row = img[20, 5:36, 0]
    assert np.all(np.diff(row) >= 0) and row[-1] - row[0] > 6.0


def test_anny_sized_mesh_covers_its_projected_disc():
    """A mesh the size of anny's (10k vertices, 20k faces) renders to the disc a sphere
    projects to: the silhouette's edge is a circle of radius f tan(asin(r / d)). (Its
    speed is `doppel bench speed`'s business, not a test's.)"""
    sphere = trimesh.creation.icosphere(subdivisions=5, radius=0.5)  # 10k v, 20k faces
    v = np.asarray(sphere.vertices)
    f = np.asarray(sphere.faces)
    cam = look_at_camera([0, -1.6, 0], [0, 0, 0], 512, 512, fov_y_deg=45)
    fr = rasterize(v, f, cam)
    radius_px = cam.K[1, 1] * np.tan(np.arcsin(0.5 / 1.6))
    assert fr.mask.sum() == pytest.approx(np.pi * radius_px**2, rel=0.02)


def test_coverage_is_the_rasterized_silhouette():
    """`coverage` (no depth test; for a closed mesh only the faces towards the camera)
    covers exactly the pixels `rasterize` covers, each with a triangle that covers it."""
    from worker.render.raster import coverage

    sphere = trimesh.creation.icosphere(subdivisions=4, radius=0.5)
    v = np.asarray(sphere.vertices) + [0.1, 0.0, 0.05]
    f = np.asarray(sphere.faces)
    cam = look_at_camera([0, -1.6, 0.3], [0, 0, 0], 160, 120, fov_y_deg=45)
    full = rasterize(v, f, cam)
    for closed in (False, True):
        fid = coverage(v, f, cam, closed=closed)
        assert np.array_equal(fid >= 0, full.mask)
        ys, xs = np.nonzero(fid >= 0)
        tri = cam.project(v)[0][f[fid[ys, xs]]]  # (N, 3, 2): the pixel lies in its triangle
        e = [np.cross(tri[:, (k + 1) % 3] - tri[:, k], np.stack([xs, ys], 1) - tri[:, k])
             for k in range(3)]
        s = np.sign(np.stack(e, 1))
        assert (np.all(s >= 0, 1) | np.all(s <= 0, 1)).all()


def test_project_torch_matches_project_and_is_differentiable():
    import torch

    from worker.render.camera import look_at_camera

    cam = look_at_camera(np.array([0.3, -3.0, 1.2]), np.array([0.0, 0.0, 0.9]), 320, 240)
    pts = np.random.default_rng(1).normal(size=(50, 3)) * 0.3 + [0, 0, 0.9]
    want, zw = cam.project(pts)
    x = torch.tensor(pts, requires_grad=True)
    got, z = cam.project_torch(x)
    np.testing.assert_allclose(got.detach().numpy(), want, atol=1e-9)
    np.testing.assert_allclose(z.detach().numpy(), zw, atol=1e-12)
    got.sum().backward()
    assert torch.isfinite(x.grad).all() and x.grad.abs().sum() > 0


def test_row_spans_cover_the_pixel_centres_inside_each_triangle():
    """Random triangles, some reaching past the image's edges, some thin: each covers
    exactly the pixel centres strictly inside it (a brute-force sign test at every
    centre; random corners put no centre on an edge)."""
    from worker.render.raster import coverage

    rng = np.random.default_rng(3)
    cam = _screen_camera(40, 30)
    cols, rows = np.meshgrid(np.arange(40), np.arange(30))
    p = np.stack([cols, rows], -1).reshape(-1, 2).astype(np.float64)
    for i in range(60):
        corners = rng.uniform([-15, -10], [55, 40], (3, 2))
        if i % 4 == 0:  # a sliver
            corners[2] = corners[0] + (corners[1] - corners[0]) * 0.7 + rng.normal(0, 0.3, 2)
        v = _at_pixels(corners, z=2.0)
        a = [corners[(k + 1) % 3] - corners[k] for k in range(3)]
        s = np.stack([a[k][0] * (p[:, 1] - corners[k][1]) - a[k][1] * (p[:, 0] - corners[k][0])
                      for k in range(3)], 1)
        inside = (np.all(s > 0, 1) | np.all(s < 0, 1)).reshape(30, 40)
        np.testing.assert_array_equal(rasterize(v, [[0, 1, 2]], cam).mask, inside)
        np.testing.assert_array_equal(coverage(v, [[0, 1, 2]], cam) >= 0, inside)
