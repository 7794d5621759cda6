"""Texture baking: a body rendered with a known UV texture is baked back from its frames."""

from __future__ import annotations

import numpy as np

from tests.helpers.avatars import synthetic_avatar
from tests.helpers.textures import SIZE, baked, known_texture, render_frames
from worker.render.raster import sample_bilinear
from worker.texture.bake import (
    bake_texture,
    diffuse_vertex_colors,
    pick_views,
    push_pull,
    texel_map,
    texels_seen_share,
    texture_coverage,
)


def _mae(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return np.abs(a.astype(np.float64) - b.astype(np.float64)).mean(-1)


def test_texel_map_follows_the_v_up_row_convention():
    # one triangle over the lower-left half of UV space (v up): rows near the bottom
    uv = np.array([[0.0, 0.0], [1.0, 0.0], [0.0, 1.0]])
    tm = texel_map(uv, np.array([[0, 1, 2]]), 16)
    assert tm.island[15, 0] and not tm.island[0, 15]
    row, col = np.divmod(tm.index, 16)
    got = np.einsum("nk,kc->nc", tm.bary, uv)  # the UV point each texel shows
    want = np.stack([(col + 0.5) / 16, 1.0 - (row + 0.5) / 16], 1)
    np.testing.assert_allclose(got, want, atol=1e-6)
    # centres on or below the diagonal (the rasterizer's tie rule gives the edge to it)
    assert tm.island.sum() == 16 * 17 // 2


def test_bake_reproduces_the_known_texture():
    av, tex, images, masks, bake = baked()
    seen = (bake.weight > 0) & bake.island
    # measured: 0.81 of the atlas seen, mean abs error 2.0 / 255 on seen texels
    assert 0.75 < bake.seen_share < 0.9
    assert bake.texture.shape == (SIZE, SIZE, 3) and bake.texture.dtype == np.uint8
    err = _mae(bake.texture, tex)[seen]
    assert err.mean() < 3.5
    assert np.median(err) < 1.5
    # a v flip (or a transposed atlas) would not match
    assert _mae(bake.texture, tex[::-1])[seen].mean() > 30
    assert _mae(bake.texture, tex.transpose(1, 0, 2))[seen].mean() > 20
    np.testing.assert_array_equal(bake.views, np.arange(av.num_frames))


def test_views_sampled_in_two_processes_give_the_same_bake():
    av, _, images, masks, bake = baked()
    seen: list[float] = []
    two = bake_texture(av, images, masks, size=SIZE, workers=2, progress=seen.append)
    np.testing.assert_array_equal(two.texture, bake.texture)
    np.testing.assert_array_equal(two.weight, bake.weight)
    assert seen[-1] == 1.0 and seen == sorted(seen)


def test_rerendering_with_the_baked_texture_matches_the_frames():
    av, tex, images, masks, bake = baked()
    again, _ = render_frames(av, bake.texture)
    errs = [_mae(a, b)[m > 0].mean() for a, b, m in zip(again, images, masks, strict=True)]
    # measured: 1.5-2.0 per frame (edges of the checker, resampled twice)
    assert max(errs) < 3.5, errs


def test_no_black_at_seams_and_gutters_are_filled():
    av, tex, images, masks, bake = baked()
    # the known texture is bright everywhere: the bake must be too, islands or not
    assert bake.texture.astype(np.int64).sum(-1).min() > 100
    # sampling exactly at the triangle corners (island borders, where bilinear lookups
    # reach outside the islands) of well-seen triangles matches the known texture
    corner_uv = av.uv[av.face_uv].reshape(-1, 2)
    w = sample_bilinear(bake.weight, corner_uv)[:, 0]
    good = w > 0.3
    want = sample_bilinear(tex, corner_uv[good])
    err = np.abs(sample_bilinear(bake.texture, corner_uv[good]) - want).mean()
    black = bake.texture * bake.island[..., None]  # the same bake without its gutters
    err_black = np.abs(sample_bilinear(black, corner_uv[good]) - want).mean()
    assert good.mean() > 0.45
    assert err < 3.0 and err_black > err + 1.0  # measured 2.2 and 3.7


def test_unseen_texels_come_from_their_surface_neighbours():
    av = synthetic_avatar()
    tex = np.zeros((SIZE, SIZE, 3), np.uint8)
    tex[:] = (200, 80, 40)  # one colour everywhere: every fill must give it back
    images, masks = render_frames(av, tex)
    bake = bake_texture(av, images, masks, size=SIZE, max_views=1)  # frame 0 only
    assert bake.seen_share < 0.5
    unseen = bake.island & (bake.weight == 0)
    assert unseen.sum() > 0.4 * bake.island.sum()
    assert _mae(bake.texture, tex).max() <= 1.0


def test_hidden_and_masked_texels_get_no_weight():
    av = synthetic_avatar()
    tex = known_texture(SIZE)
    images, masks = render_frames(av, tex)
    front = bake_texture(av, images, masks, size=SIZE, max_views=1)
    assert list(front.views) == [0]
    # texels on surface that faces away from the camera (the back, +Y at frame 0)
    from worker.render.raster import vertex_normals

    tm = texel_map(av.uv, av.face_uv, SIZE)
    n = vertex_normals(av.posed(0), av.faces)
    nt = np.einsum("nk,nkc->nc", tm.bary, n[av.faces[tm.face]])
    w = front.weight.ravel()[tm.index]
    assert (w[nt[:, 1] > 0.3] == 0).all()
    assert (w[nt[:, 1] < -0.8] > 0).mean() > 0.6  # most of the front is seen
    # a frame whose mask is empty contributes nothing; an all-zero mask set sees nothing
    m = masks.copy()
    m[1] = 0
    a = bake_texture(av, images, m, size=SIZE)
    assert 1 not in a.views
    cov, island = texture_coverage(av, m, size=SIZE)
    np.testing.assert_allclose(cov, a.weight, atol=1e-5)
    assert texels_seen_share(cov, island) == a.seen_share
    none, island = texture_coverage(av, np.zeros_like(masks), size=SIZE)
    assert texels_seen_share(none, island) == 0.0


def test_views_are_spread_over_the_clip():
    v = pick_views(53, 24)
    assert len(v) == 24 and v[0] == 0 and v[-1] == 52
    assert np.all(np.diff(v) >= 2) and np.all(np.diff(v) <= 3)
    usable = np.ones(53, bool)
    usable[:10] = False
    assert pick_views(53, 24, usable)[0] == 10
    np.testing.assert_array_equal(pick_views(5, 24), np.arange(5))


def test_fill_helpers():
    # push-pull reproduces a linear ramp from a sparse sample of it
    yy, xx = np.mgrid[0:64, 0:64].astype(np.float32)
    ramp = np.stack([xx, yy, xx + yy], -1)
    known = np.zeros((64, 64), bool)
    known[8:56:4, 8:56:4] = True
    out = push_pull(ramp * known[..., None], known)
    np.testing.assert_array_equal(out[known], ramp[known])
    inner = np.zeros_like(known)
    inner[12:52, 12:52] = True
    assert np.abs(out - ramp)[inner].mean() < 2.5  # measured 1.6
    # mesh diffusion: a strip of 2 x 5 vertices, colours known at the ends only
    faces = np.array([[i, i + 1, i + 5] for i in range(4)] + [[i + 1, i + 6, i + 5]
                                                            for i in range(4)])
    col = np.zeros((10, 1), np.float32)
    known = np.zeros(10, bool)
    known[[0, 5]] = True
    col[[0, 5]] = 10.0
    out = diffuse_vertex_colors(col, known, faces)
    np.testing.assert_allclose(out, 10.0)


def test_borders_extend_from_the_nearest_known_texel():
    from worker.texture.bake import extend_borders

    color = np.zeros((20, 20, 3), np.float32)
    known = np.zeros((20, 20), bool)
    known[5:8, 5:8] = True
    color[5:8, 5:8] = 100.0
    known[5:8, 14] = True
    color[5:8, 14] = 200.0
    out, grown = extend_borders(color, known, 2)
    assert grown[5, 3] and not grown[5, 2] and grown[9, 6] and not grown[10, 6]
    assert out[6, 3, 0] == 100.0 and out[6, 16, 0] == 200.0 and out[6, 12, 0] == 200.0
    np.testing.assert_array_equal(out[known], color[known])
    assert np.all(out[~grown] == 0.0)
