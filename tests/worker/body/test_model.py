"""The anny helpers a fit leans on: skinning a vertex subset, sparse keypoints."""

import roma
import torch

from worker.body import model as body


def _poses(T: int = 4) -> torch.Tensor:
    torch.manual_seed(0)
    m = body.model()
    P = torch.eye(4).repeat(T, len(m.bone_labels), 1, 1)
    P[:, 1:, :3, :3] = roma.rotvec_to_rotmat(0.3 * torch.randn(T, len(m.bone_labels) - 1, 3))
    P[:, 0, :3, 3] = torch.randn(T, 3)
    return P


def test_pose_subset_matches_the_full_model():
    P, pheno = _poses(), torch.tensor([0.2, 0.7, 0.4, 0.6, 0.3, 0.8])
    full = body.model()(pose_parameters=P, phenotype_kwargs=pheno[None])
    subset = body.vertex_subset(torch.arange(0, 13718, 7))
    part = body.pose_subset(P, pheno, subset.ids)
    assert part["vertices"].shape == (4, len(subset.ids), 3)
    assert torch.allclose(part["vertices"], full["vertices"][:, subset.ids], atol=1e-5)
    assert torch.allclose(part["bone_poses"], full["bone_poses"], atol=1e-6)
    assert torch.equal(subset.ids[subset.surface], torch.arange(0, 13718, 7))
    # keypoints from the subset: within half a millimetre of anny's dense regressor
    dense = body.keypoint_regressor()(full)
    sparse = subset.keypoints(part["vertices"])
    assert float((dense - sparse).norm(dim=-1).max()) < 5e-4


def test_pose_subset_is_differentiable():
    P = _poses(2).requires_grad_(True)
    pheno = torch.full((6,), 0.5, requires_grad=True)
    out = body.pose_subset(P, pheno, torch.arange(0, 13718, 50))
    out["vertices"].sum().backward()
    assert P.grad.abs().sum() > 0 and pheno.grad.abs().sum() > 0


def test_sparse_skinning_and_its_gradients_match_a_dense_blend():
    ids = torch.arange(0, 13718, 40)
    x = body.rest_model(torch.full((6,), 0.5))["rest_vertices"][0, ids].detach()
    A = torch.eye(4).repeat(3, 104, 1, 1) + 0.1 * torch.randn(3, 104, 4, 4)
    W = body.model().dense_vertex_bone_weights[ids].float()  # (S, B)
    g = torch.randn(3, len(ids), 3)
    grads = []
    for sparse in (True, False):
        a, xx = A.clone().requires_grad_(True), x.clone().requires_grad_(True)
        if sparse:
            v = body.lbs_sparse(xx, body.subset_weights(ids), a)
        else:  # autograd through the dense blend of the bones' transforms
            blend = torch.einsum("sb,tbij->tsij", W, a[..., :3, :])
            v = (blend[..., :3] @ xx[None, :, :, None])[..., 0] + blend[..., 3]
        (v * g).sum().backward()
        grads.append((v.detach(), a.grad, xx.grad))
    for s, d in zip(*grads, strict=True):
        assert torch.allclose(s, d, atol=1e-5, rtol=1e-5), float((s - d).abs().max())
