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
