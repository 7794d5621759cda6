"""anny's per-vertex body parts: every part present, where anatomy says, joined as the
skeleton joins them."""

from __future__ import annotations

import numpy as np
import torch

from worker.body import parts
from worker.body.model import model


def test_bone_names_map_to_the_paper_parts():
    assert parts.PARTS[parts.part_of_bone("toe2-3.R")] == "foot.R"
    assert parts.PARTS[parts.part_of_bone("finger1-1.L")] == "hand.L"
    assert parts.PARTS[parts.part_of_bone("wrist.L")] == "hand.L"
    assert parts.PARTS[parts.part_of_bone("lowerarm02.R")] == "lowerarm.R"
    assert parts.PARTS[parts.part_of_bone("neck02")] == "head"
    assert parts.PARTS[parts.part_of_bone("spine03")] == "torso"
    assert parts.PARTS[parts.part_of_bone("pelvis.L")] == "torso"


def test_vertex_parts_sit_where_anatomy_says():
    m = model()
    lab = parts.anny_vertex_parts()
    assert lab.shape == (13718,) and lab.dtype == np.int8
    assert set(np.unique(lab)) == set(range(len(parts.PARTS)))
    with torch.no_grad():
        rest = m(phenotype_kwargs=torch.full((1, 6), 0.5))["rest_vertices"][0].numpy()
    z = {p: rest[lab == parts.PART_INDEX[p], 2].mean() for p in parts.PARTS}
    assert z["head"] > z["torso"] > z["upperleg.L"] > z["lowerleg.L"] > z["foot.L"]
    assert z["upperarm.R"] > z["lowerarm.R"] > z["hand.R"]
    for side, sgn in (("L", 1), ("R", -1)):  # the model's left is +X
        for p in ("upperarm", "lowerarm", "hand", "upperleg", "lowerleg", "foot"):
            assert sgn * rest[lab == parts.PART_INDEX[f"{p}.{side}"], 0].mean() > 0.05


def test_adjacency_follows_the_skeleton():
    m = model()
    adj = parts.adjacency(list(m.bone_labels), np.asarray(m.bone_parents))
    ix = parts.PART_INDEX
    assert adj[ix["hand.L"], ix["lowerarm.L"]] and adj[ix["torso"], ix["upperleg.R"]]
    assert not adj[ix["upperleg.L"], ix["upperleg.R"]]
    assert not adj[ix["hand.L"], ix["torso"]]
    assert (adj == adj.T).all() and adj.sum() == 14 + 2 * 13  # a tree of 14 parts


def test_hands_and_head_get_the_papers_stronger_regularisation():
    names = ("head", "hand.R", "torso", "upperleg.L", "foot.L")
    lab = np.array([parts.PART_INDEX[p] for p in names])
    assert parts.regularisation(lab).tolist() == [5.0, 3.0, 1.0, 1.0, 3.0]


def test_face_parts_take_the_majority_corner():
    faces = np.array([[0, 1, 2], [2, 3, 4]])
    labels = np.array([1, 2, 2, 5, 7], np.int8)
    assert parts.face_parts(faces, labels).tolist() == [2, 2]
