"""The anny body model, loaded once per process, and the fixed frames we use with it.

anny is Z-up, metres, front facing -Y, the model's left at +X. Fits and avatars live in
anny's world; `ANNY_TO_CAMERA` maps it into the OpenCV camera frame of a person facing the
camera (x right, y down, z forward) and `ANNY_TO_GLTF` into glTF's Y-up frame.
"""

from __future__ import annotations

import functools
from dataclasses import dataclass

import numpy as np
import torch

# cam = ANNY_TO_CAMERA @ anny: up (+Z) -> -y, back (+Y) -> +z (away from the camera).
ANNY_TO_CAMERA = np.array([[1, 0, 0], [0, 0, -1], [0, 1, 0]], np.float64)
# glTF: (x, y, z) -> (x, z, -y); the body then faces +Z with its left at +X.
ANNY_TO_GLTF = np.array([[1, 0, 0], [0, 0, 1], [0, -1, 0]], np.float64)

# The bones a body fit moves (the rest follow their parents): spine, limbs, neck, head.
FIT_BONES = (
    "root", "pelvis.L", "pelvis.R", "upperleg01.L", "upperleg02.L", "lowerleg01.L",
    "lowerleg02.L", "foot.L", "upperleg01.R", "upperleg02.R", "lowerleg01.R", "lowerleg02.R",
    "foot.R", "spine05", "spine04", "spine03", "spine02", "spine01", "clavicle.L",
    "shoulder01.L", "upperarm01.L", "upperarm02.L", "lowerarm01.L", "lowerarm02.L",
    "wrist.L", "clavicle.R", "shoulder01.R", "upperarm01.R", "upperarm02.R", "lowerarm01.R",
    "lowerarm02.R", "wrist.R", "neck01", "neck02", "neck03", "head",
)


@functools.lru_cache(maxsize=4)
def model(device: str = "cpu"):
    """anny's default rig and topology (13718 vertices), float32, linear blend skinning."""
    import anny

    m = anny.Anny(skinning_method="lbs").to(dtype=torch.float32, device=device)
    return m


@functools.lru_cache(maxsize=1)
def keypoint_regressor():
    """anny's COCO regressor: 17 COCO keypoints + 6 foot points per body, (B, 23, 3)."""
    import anny

    return anny.KeypointsRegressor.coco(model())


def skin_matrix(skin_indices: np.ndarray, skin_weights: np.ndarray, num_bones: int):
    """The skinning weights (V, K) of `skin_indices` / `skin_weights` as a scipy CSR
    matrix (V, num_bones) float64 without the zero weights (anny's vertices have 9 slots
    but 2.5 bones on average): blending by it is a third of the time of gathering a
    transform per slot."""
    import scipy.sparse as sp

    V, K = skin_indices.shape
    w = np.asarray(skin_weights, np.float64).ravel()
    keep = w != 0
    rows = np.repeat(np.arange(V), K)[keep]
    return sp.csr_matrix((w[keep], (rows, np.asarray(skin_indices).ravel()[keep])),
                         shape=(V, num_bones))


def skin_transforms(skin_indices: np.ndarray, skin_weights: np.ndarray,
                    bone_poses: np.ndarray, rest_bone_poses: np.ndarray,
                    skin=None) -> np.ndarray:
    """(V, 4, 4) float64 blended skinning transform of every vertex (rest -> posed), the
    matrices `lbs` applies. skin_indices, skin_weights: (V, K); bone_poses,
    rest_bone_poses: (B, 4, 4) world transforms of the bones (one frame); skin: their
    `skin_matrix` when the caller keeps it (`Avatar.skin`; built here otherwise)."""
    rel = np.asarray(bone_poses, np.float64) @ np.linalg.inv(rest_bone_poses)
    W = skin_matrix(skin_indices, skin_weights, len(rel)) if skin is None else skin
    return np.asarray(W @ rel.reshape(len(rel), 16)).reshape(-1, 4, 4)


def lbs(rest_vertices: np.ndarray, skin_indices: np.ndarray, skin_weights: np.ndarray,
        bone_poses: np.ndarray, rest_bone_poses: np.ndarray, skin=None) -> np.ndarray:
    """Linear blend skinning of rest-pose points.

    rest_vertices: (V, 3) metres; skin_indices, skin_weights: (V, K); bone_poses: (B, 4, 4)
    or (T, B, 4, 4) world transforms of the bones; rest_bone_poses: (B, 4, 4); skin: the
    weights' `skin_matrix` when the caller keeps it (`Avatar.skin`; built here otherwise).
    Returns (V, 3) or (T, V, 3) metres.
    """
    rel = np.asarray(bone_poses, np.float64) @ np.linalg.inv(rest_bone_poses)
    single = rel.ndim == 3
    rel = rel[None] if single else rel
    T, B = rel.shape[:2]
    W = skin_matrix(skin_indices, skin_weights, B) if skin is None else skin
    M = np.asarray(W @ rel[:, :, :3, :].transpose(1, 0, 2, 3).reshape(B, T * 12))
    M = M.reshape(-1, T, 3, 4)  # (V, T, 3, 4)
    x = np.asarray(rest_vertices, np.float64)
    out = np.einsum("vtij,vj->tvi", M[..., :3], x) + M[..., 3].transpose(1, 0, 2)
    return (out[0] if single else out).astype(np.float32)


KEYPOINT_SUPPORT = 64  # vertices kept per regressed keypoint (< 0.3 mm from the dense one)


@functools.lru_cache(maxsize=1)
def sparse_keypoints() -> tuple[torch.Tensor, torch.Tensor]:
    """anny's COCO regressor cut to its `KEYPOINT_SUPPORT` heaviest vertices per keypoint:
    vertex indices (23, k) int64 and weights (23, k) float32 summing to 1 per keypoint.
    Lets a fit skin a few thousand vertices instead of all 13718."""
    w = keypoint_regressor().regression_weights
    top = w.abs().topk(KEYPOINT_SUPPORT, dim=1).indices
    picked = w.gather(1, top)
    return top, picked / picked.sum(1, keepdim=True)


class _SparseLbs(torch.autograd.Function):
    """Linear blend skinning with fixed sparse weights: v[t, s] = (sum_b W[s, b] A[b, t])
    [x_s; 1] for bone transforms A (B, T, 3, 4) flattened to (B, T * 12), rest points x
    (S, 3) and W a scipy CSR (S, B); differentiable in A and x. Written out by hand:
    autograd's bmm for the blend's gradient cost 0.1 s a call on 53 frames.

    The homogeneous coordinate j of each point goes into the weights instead of into a
    dense (S, T * 3, 4) blend: v = sum_j (diag(x_j) W) A_j, one sparse product of
    [diag(x_0) W, .., diag(x_3) W] (S, 4 B) with the A_j stacked (4 B, T * 3); the
    gradient in A is that matrix's transpose times the output's gradient. The dense
    blend and its outer product with the points were two thirds of this function's time
    in the body fit (the outputs agree with the dense blend's to float32 rounding)."""

    @staticmethod
    def forward(ctx, a: torch.Tensor, x: torch.Tensor, w, rows) -> torch.Tensor:
        S, B, T3 = x.shape[0], a.shape[0], a.shape[1] // 4
        hom = np.concatenate([x.detach().numpy(), np.ones((S, 1), np.float32)], 1)
        scaled = _stacked(w, hom, rows, B)
        a4 = a.detach().reshape(B, T3, 4).permute(2, 0, 1).reshape(4 * B, T3).contiguous()
        ctx.scaled, ctx.w, ctx.a = scaled, w, a.detach()
        return torch.from_numpy(np.asarray(scaled @ a4.numpy()))  # (S, T * 3)

    @staticmethod
    def backward(ctx, g: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, None, None]:
        S, (B, T12) = g.shape[0], ctx.a.shape
        T3 = T12 // 4
        gn = g.contiguous().numpy()
        g_a4 = np.asarray(ctx.scaled.T @ gn)  # (4 B, T * 3)
        g_a = torch.from_numpy(g_a4).reshape(4, B, T3).permute(1, 2, 0).reshape(B, T12)
        a3 = ctx.a.reshape(B, T3, 4)[..., :3].reshape(B, T3 * 3).contiguous().numpy()
        blend = torch.from_numpy(np.asarray(ctx.w @ a3)).reshape(S, T3, 3)
        g_x = (blend * g[:, :, None]).sum(1)
        return g_a.contiguous(), g_x, None, None


def _stacked(w, hom: np.ndarray, rows: np.ndarray, num_bones: int):
    """[diag(hom_0) w, .., diag(hom_3) w] as one CSR (S, 4 num_bones): w (S, B) CSR,
    hom (S, 4) the points' homogeneous coordinates, rows (nnz,) each weight's row."""
    import scipy.sparse as sp

    S = w.shape[0]
    counts = np.diff(w.indptr)
    # row s holds its weights four times over, the j-th copy scaled by hom[s, j] and in
    # columns j B .. j B + B - 1
    data = (w.data[None] * hom[rows].T).astype(np.float32)  # (4, nnz)
    pos = np.repeat(w.indptr[:-1], counts)
    within = np.arange(w.nnz) - pos  # each weight's place in its row
    dest = (4 * pos)[None] + np.arange(4)[:, None] * counts[rows][None] + within[None]
    out_data = np.empty(4 * w.nnz, np.float32)
    out_idx = np.empty(4 * w.nnz, np.int32)
    out_data[dest.ravel()] = data.ravel()
    out_idx[dest.ravel()] = (w.indices[None] + num_bones * np.arange(4)[:, None]).ravel()
    return sp.csr_matrix((out_data, out_idx, 4 * w.indptr), shape=(S, 4 * num_bones))


_SUBSET_WEIGHTS: dict[bytes, tuple] = {}


def subset_weights(vertex_ids: torch.Tensor) -> tuple:
    """anny's skinning weights of some vertices (S,) int64 as scipy CSR float32 (S, B), with
    each stored weight's row (nnz,) int64 (cached per subset, a few at a time). A vertex
    moves with 2.5 of anny's 104 bones on average, so this is about 40 times fewer
    products than the dense weights."""
    import scipy.sparse as sp

    key = vertex_ids.numpy().tobytes()
    hit = _SUBSET_WEIGHTS.get(key)
    if hit is None:
        w = sp.csr_matrix(model().dense_vertex_bone_weights[vertex_ids].numpy()
                          .astype(np.float32))
        if len(_SUBSET_WEIGHTS) >= 8:
            _SUBSET_WEIGHTS.pop(next(iter(_SUBSET_WEIGHTS)))
        hit = _SUBSET_WEIGHTS[key] = (w, np.repeat(np.arange(w.shape[0]), np.diff(w.indptr)))
    return hit


def lbs_sparse(rest_vertices: torch.Tensor, weights: tuple,
               bone_transforms: torch.Tensor) -> torch.Tensor:
    """Linear blend skinning in torch (differentiable in the points and the transforms),
    with the weights as `subset_weights` gives them: only the non-zero weights multiply
    (a dense einsum over all bones took 0.3 s forward and back on 53 frames; this a fifth).
    rest_vertices: (S, 3) metres; bone_transforms: (T, B, 4, 4) over all of anny's bones,
    each bone's pose times the inverse of its rest pose. Returns (T, S, 3) metres."""
    T, B = bone_transforms.shape[:2]
    a = bone_transforms[..., :3, :].permute(1, 0, 2, 3).reshape(B, T * 12)
    return _SparseLbs.apply(a, rest_vertices, *weights).reshape(-1, T, 3).permute(1, 0, 2)


def pose_subset(pose_parameters: torch.Tensor, phenotype: torch.Tensor,
                vertex_ids: torch.Tensor, offsets: torch.Tensor | None = None,
                rest: dict[str, torch.Tensor] | None = None) -> dict[str, torch.Tensor]:
    """anny posed, skinning only some vertices (differentiable).

    pose_parameters: (T, B, 4, 4) anny's local pose parameters; phenotype: (6,) in 0..1;
    vertex_ids: (S,) int64; offsets: (S, 3) metres added to those vertices at rest before
    skinning, or None; rest: `rest_model(phenotype)` when the phenotype is not being
    fitted (saves building it every call). Returns "vertices" (T, S, 3) metres of those
    vertices, "bone_poses" (T, B, 4, 4), "rest_vertices" (1, V, 3) and "rest_bone_poses"."""
    m = model()
    if rest is None:
        rest = rest_model(phenotype)
    transforms, bone_poses = m.get_bone_transforms(pose_parameters, rest["rest_bone_poses"])
    rest_sub = rest["rest_vertices"][0, vertex_ids]
    if offsets is not None:
        rest_sub = rest_sub + offsets
    verts = lbs_sparse(rest_sub, subset_weights(vertex_ids), transforms)
    return {"vertices": verts,
            "bone_poses": bone_poses, "rest_vertices": rest["rest_vertices"],
            "rest_bone_poses": rest["rest_bone_poses"]}


def rest_model(phenotype: torch.Tensor) -> dict[str, torch.Tensor]:
    """anny's rest model of a phenotype (6,) in 0..1 (differentiable): "rest_vertices"
    (1, V, 3) metres and "rest_bone_poses" (1, B, 4, 4), as `pose_subset` skins them."""
    m = model()
    eye = torch.eye(4).repeat(1, len(m.bone_labels), 1, 1)
    _, pheno, local, face = m.get_tensor_inputs(eye, phenotype[None], None, None)
    return m.get_rest_model(m._get_phenotype_blendshape_coefficients(pheno, local, face))


@dataclass(frozen=True)
class VertexSubset:
    """The vertices a fit skins: some surface vertices plus the keypoints' support.

    ids: (S,) int64 anny vertex indices, sorted; surface: (N,) int64 positions in `ids` of
    the surface vertices asked for; kp_pos: (23, k) positions in `ids` of each keypoint's
    support, kp_weights: (23, k) float32."""

    ids: torch.Tensor
    surface: torch.Tensor
    kp_pos: torch.Tensor
    kp_weights: torch.Tensor

    def keypoints(self, vertices: torch.Tensor) -> torch.Tensor:
        """anny's 23 COCO keypoints (T, 23, 3) from the subset's posed vertices (T, S, 3)."""
        return torch.einsum("ks,tksd->tkd", self.kp_weights, vertices[:, self.kp_pos])


def vertex_subset(surface_ids: torch.Tensor) -> VertexSubset:
    """A `VertexSubset` of the given surface vertices (N,) int64 and the keypoints."""
    kid, kw = sparse_keypoints()
    ids = torch.unique(torch.cat([surface_ids, kid.flatten()]))
    return VertexSubset(ids, torch.searchsorted(ids, surface_ids),
                        torch.searchsorted(ids, kid), kw)
