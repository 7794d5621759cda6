"""Occlusion-aware instance masks on two rendered anny bodies, one partly behind the other:
each pixel goes to the nearer body, whatever MediaPipe's masks claimed."""

from dataclasses import replace

import numpy as np
import pytest

from tests.worker.test_texture import synthetic_avatar
from worker.perception.instances import (
    instance_masks,
    label_frame,
    masked_iou,
    match_iou,
    visible_iou,
)
from worker.render.raster import rasterize


@pytest.fixture(scope="module")
def pair():
    """Two bodies (4 frames, 256 x 384 camera): A near, B 0.8 m farther and 0.25 m to the
    side, so A hides part of B; the truth from one rasterization of both meshes together."""
    base = synthetic_avatar(frames=4)
    a = base.with_root_shifts(np.tile([-0.1, 0.0, 0.0], (4, 1)))
    b = base.with_root_shifts(np.tile([0.15, 0.8, 0.0], (4, 1)))
    V = len(base.rest_vertices)
    truth = np.zeros((2, 4, base.camera.height, base.camera.width), np.uint8)
    for t in range(4):
        verts = np.concatenate([a.posed(t, refined=False, with_offsets=False),
                                b.posed(t, refined=False, with_offsets=False)])
        faces = np.concatenate([base.faces, base.faces + V])
        fid = rasterize(verts, faces, base.camera).face_id
        truth[0, t] = (fid >= 0) & (fid < len(base.faces))
        truth[1, t] = fid >= len(base.faces)
    return a, b, truth


def test_each_pixel_goes_to_the_nearer_body(pair):
    a, b, truth = pair
    assert truth[1].sum() > 0 and (truth[0] & truth[1]).sum() == 0
    # MediaPipe-like masks: A's spills over all of B, B's is only B's visible part eroded
    union = (truth[0] | truth[1]).astype(np.uint8)
    observed = [union, truth[1] * 0]
    observed[1][:, 2:-2, 2:-2] = truth[1][:, 2:-2, 2:-2] & truth[1][:, :-4, 2:-2] \
        & truth[1][:, 4:, 2:-2]
    # the fits are 1 cm off the truth
    fa = a.with_root_shifts(np.tile([0.01, 0.0, 0.0], (4, 1)))
    fb = b.with_root_shifts(np.tile([0.0, 0.0, 0.01], (4, 1)))
    inst = instance_masks([fa, fb], observed)
    iou, assign = match_iou(inst.visible, truth)
    assert list(assign) == [0, 1]
    assert iou[0, 0] > 0.95 and iou[1, 1] > 0.9, iou  # measured 0.99 and 0.96
    # B is behind A where they overlap, A behind nobody
    assert inst.hidden[1].sum() > 0 and inst.hidden[0].sum() == 0
    # the masks say so in every frame, and the fitted bodies agree
    assert inst.order == [{"pair": [0, 1], "frames": 4, "a_in_front": 1.0,
                           "observed_frames": 4, "agree": 1.0}]
    assert [(o.front, o.back) for o in inst.in_front] == [(0, 1)] * 4
    # the hidden pixels are not scored: B's own fit scores well on what is visible
    none = np.zeros_like(inst.hidden[1, 0])
    scored = visible_iou(fb, 0, inst.visible[1, 0], inst.hidden[1, 0])
    assert scored > visible_iou(fb, 0, inst.visible[1, 0], none) + 0.1, scored
    # the bodies as drawn are kept, so the stages score them without drawing them again
    drawn = rasterize(fb.posed(0, refined=False, with_offsets=False), fb.faces, fb.camera).mask
    assert (inst.rendered[1, 0] == drawn).all()
    assert masked_iou(drawn, inst.visible[1, 0], inst.hidden[1, 0]) == \
        visible_iou(replace(fb, offsets=fb.offsets * 0), 0, inst.visible[1, 0], inst.hidden[1, 0])
    assert (inst.rendered >= inst.hidden).all() and inst.rendered[1].sum() > inst.visible[1].sum()
    # with the depth order reversed (B in front) the masks are wrong
    far = fa.with_root_shifts(np.tile([0.0, 1.6, 0.0], (4, 1)))
    wrong, _ = match_iou(instance_masks([far, fb], observed).visible, truth)
    assert wrong[1, 1] < iou[1, 1] - 0.1


def test_a_person_pose_missed_gets_their_pixels_from_the_foreground(pair):
    a, b, truth = pair
    union = (truth[0] | truth[1]).astype(np.uint8)
    # Pose found only A (its mask exactly A's pixels); the selfie segmentation sees both
    observed = [truth[0].copy(), np.zeros_like(truth[1])]
    without = instance_masks([a, b], observed)
    with_fg = instance_masks([a, b], observed, foreground=union)
    iou0, _ = match_iou(without.visible, truth)
    iou1, _ = match_iou(with_fg.visible, truth)
    assert iou0[1, 1] < 0.1 and iou1[1, 1] > 0.95, (iou0, iou1)  # measured 0.0 and 1.0
    assert iou1[0, 0] == pytest.approx(iou0[0, 0])  # A's own mask is left as it was


def test_a_person_pose_missed_takes_nothing_from_one_it_found():
    """A body Pose missed (only interpolated) drawn in front of a person it found does not
    take that person's pixels; it keeps the foreground nobody found claims."""
    depth_a = np.full((4, 6), np.inf, np.float32)
    depth_a[:, :3] = 2.0  # A, found: its mask the left half
    depth_b = np.full((4, 6), np.inf, np.float32)
    depth_b[:, 2:] = 1.0  # B, missed, drawn in front of A's column 2
    mask_a = np.zeros((4, 6), np.uint8)
    mask_a[:, :3] = 1
    labels, front = label_frame([depth_a, depth_b], [mask_a, None], 0.0,
                                foreground=np.ones((4, 6), np.uint8))
    assert (front[:, 2] == 1).all() and (labels[:, :3] == 0).all()
    assert (labels[:, 3:] == 1).all()



def test_a_found_persons_mask_spilt_far_from_their_body_goes_to_the_one_missed():
    """MediaPipe's mask of the near person spills over the half-hidden far one: the part
    of it more than `spill_px` from the near person's own rendered body goes to the body
    drawn there (the far person, missed by Pose); the part beside their body stays theirs."""
    depth_a = np.full((4, 10), np.inf, np.float32)
    depth_a[:, :3] = 1.0  # A, found, in front: body in columns 0-2
    depth_b = np.full((4, 10), np.inf, np.float32)
    depth_b[:, 2:] = 2.0  # B, missed, behind A, drawn from column 2 on
    mask_a = np.zeros((4, 10), np.uint8)
    mask_a[:, :8] = 1  # A's mask spills over B up to column 7
    labels, _ = label_frame([depth_a, depth_b], [mask_a, None], 0.0,
                            foreground=np.ones((4, 10), np.uint8), spill_px=2.5)
    assert (labels[:, :3] == 0).all()  # A's body
    assert (labels[:, 3:5] == 0).all()  # within 2 px of it: still A's
    assert (labels[:, 6:] == 1).all()  # 3 px and farther: B's, whose body is seen there
    strict, _ = label_frame([depth_a, depth_b], [mask_a, None], 0.0,
                            foreground=np.ones((4, 10), np.uint8))
    assert (strict[:, :8] == 0).all()  # without the spill distance A keeps all its mask


def test_a_body_drawn_past_its_outline_takes_no_pixel_just_outside_the_others_body():
    """Two people Pose found: B's body, in front, is drawn over pixels of A's mask. Where A's
    body is drawn too (a real occlusion) they are B's; just outside A's body (within
    `own_px`, and nearer A's body than B's own mask) A's mask keeps them; farther, B's."""
    depth_a = np.full((4, 12), np.inf, np.float32)
    depth_a[:, :4] = 2.0  # A, behind: body in columns 0-3
    depth_b = np.full((4, 12), np.inf, np.float32)
    depth_b[:, 2:] = 1.0  # B, in front: drawn from column 2 on
    mask_a = np.zeros((4, 12), np.uint8)
    mask_a[:, :7] = 1  # A's mask up to column 6
    mask_b = np.zeros((4, 12), np.uint8)
    mask_b[:, 7:] = 1  # B's from column 7
    labels, _ = label_frame([depth_a, depth_b], [mask_a, mask_b], 0.0, own_px=2.5)
    assert (labels[:, 2:4] == 1).all()  # both bodies drawn: the nearer, B
    assert (labels[:, 4] == 0).all()  # 1 px outside A's body, 3 px from B's mask: A's
    assert (labels[:, 5] == 1).all()  # as near B's mask as A's body: B's
    assert (labels[:, 6:] == 1).all()  # beyond own_px: B's body decides
    plain, _ = label_frame([depth_a, depth_b], [mask_a, mask_b], 0.0)
    assert (plain[:, 2:] == 1).all()  # without it B's body takes all it covers
