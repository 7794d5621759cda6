"""Previews of a fitted avatar: the mesh over the input frames, and a textured turntable.

`overlay_video`: every used frame with the refined, Lambert-shaded fit drawn
semi-transparently over it, at the avatar's fps. The file is an MP4 with VP9 video
('vp09', which browsers play), encoded by PyAV's libvpx at its real-time setting, or by
OpenCV's writer where PyAV is missing (same codec, 20-45x slower: its encoder settings
cannot be set), else MPEG-4 Part 2 ('mp4v', which most desktop players but not all
browsers play); H.264 ('avc1') has no encoder in the opencv-python wheels.

`turntable`: front, side (the body's left, +X) and back views of the textured avatar in
its rest pose plus D, side by side on a plain background.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from fractions import Fraction
from pathlib import Path

import cv2
import numpy as np

from worker.body.avatar import Avatar
from worker.render.camera import Camera, look_at_camera
from worker.render.raster import (
    interpolate_vertex,
    lambert,
    lambert_at,
    rasterize,
    shade_texture,
    vertex_normals,
)

FIT_COLOR = (110.0, 190.0, 255.0)  # RGB of the drawn fit
CODECS = ("vp09", "mp4v")  # tried in this order
# libvpx's real-time mode at speed 6 and constant quality 30: on the real GIF's 40 frames
# (512 px) 0.45 s and 218 kB, against OpenCV's VP9 writer's 10.0 s and 875 kB, at the
# same fidelity (PSNR 37.7 vs 37.6 dB)
VP9_OPTIONS = {"deadline": "realtime", "cpu-used": "6", "crf": "30"}
# RGB of each person's fit in a multi-person overlay (the first is `FIT_COLOR`)
PERSON_COLORS = ((110.0, 190.0, 255.0), (255.0, 140.0, 60.0), (120.0, 220.0, 110.0),
                 (230.0, 100.0, 200.0), (250.0, 230.0, 90.0), (90.0, 230.0, 230.0))


def shaded_fit(vertices: np.ndarray, faces: np.ndarray, camera: Camera,
               color: Sequence[float] = FIT_COLOR) -> tuple[np.ndarray, np.ndarray]:
    """The mesh as seen by camera, one colour, lit from the camera and a little above.

    vertices: (V, 3) metres (world); faces: (F, 3). Returns (image (H, W, 3) float32 RGB
    0-255, mask (H, W) bool).
    """
    mask, shade = _fit_shade(vertices, faces, camera)
    img = np.zeros(mask.shape + (3,), np.float32)
    img[mask] = shade[:, None] * np.asarray(color, np.float32)
    return img, mask


def _fit_shade(vertices: np.ndarray, faces: np.ndarray, camera: Camera
               ) -> tuple[np.ndarray, np.ndarray]:
    """`shaded_fit`'s coverage (H, W) bool and Lambert intensity (N,) float32 of its N
    covered pixels (row-major order), computed at those pixels alone: at 720 px most of
    a frame is background."""
    frags = rasterize(vertices, faces, camera, cull_backfaces=True)  # closed mesh: 2x faster
    mask = frags.mask
    corner = vertex_normals(vertices, faces)[np.asarray(faces)[frags.face_id[mask]]]
    n = np.einsum("nk,nkc->nc", frags.bary[mask], corner.astype(np.float32))
    centre = np.asarray(vertices, np.float64).mean(0)
    to_cam = camera.center - centre
    light = to_cam / np.linalg.norm(to_cam) + np.array([0.0, 0.0, 0.6])
    return mask, lambert_at(n, light, ambient=0.35)


def overlay_frames(avatar: Avatar, images: Sequence[np.ndarray], alpha: float = 0.55,
                   max_side: int = 720,
                   progress: Callable[[float], None] | None = None) -> list[np.ndarray]:
    """The fit drawn over each used frame.

    images: the sampled frames (H, W, 3) uint8 RGB, indexed by `avatar.sample_indices`.
    alpha: opacity of the mesh. max_side: frames with a longer side are downscaled first
    (pixels). Returns T images (h, w, 3) uint8 RGB.
    """
    cam = avatar.camera
    scale = min(1.0, max_side / max(cam.width, cam.height))
    rcam = cam.scaled(scale) if scale < 1.0 else cam
    color = np.asarray(FIT_COLOR, np.float32)
    out = []
    T = avatar.num_frames
    for t in range(T):
        img = np.asarray(images[int(avatar.sample_indices[t])])
        if scale < 1.0:
            img = cv2.resize(img, (rcam.width, rcam.height), interpolation=cv2.INTER_AREA)
        mask, shade = _fit_shade(avatar.posed(t), avatar.faces, rcam)
        blend = np.array(img, np.uint8)  # only the covered pixels change
        mixed = (1.0 - alpha) * img[mask].astype(np.float32) + alpha * (shade[:, None] * color)
        blend[mask] = np.clip(np.rint(mixed), 0, 255).astype(np.uint8)
        out.append(blend)
        if progress is not None:
            progress((t + 1) / T)
    return out


def _write_vp9(path: Path, frames: Sequence[np.ndarray], fps: float) -> bool:
    """VP9 in MP4 through PyAV (`VP9_OPTIONS`); False when PyAV or its VP9 encoder is
    missing or the encoder refuses the frames."""
    try:
        import av
    except ImportError:
        return False
    if "libvpx-vp9" not in av.codecs_available:
        return False
    h, w = frames[0].shape[:2]
    try:
        with av.open(str(path), "w") as out:
            stream = out.add_stream("libvpx-vp9", rate=Fraction(fps).limit_denominator(1001))
            stream.width, stream.height, stream.pix_fmt = w, h, "yuv420p"
            stream.bit_rate = 0  # quality from crf alone
            stream.options = VP9_OPTIONS
            for f in frames:
                image = av.VideoFrame.from_ndarray(np.ascontiguousarray(f, np.uint8),
                                                   format="rgb24")
                out.mux(stream.encode(image))
            out.mux(stream.encode())
    except (av.FFmpegError, ValueError):
        return False
    return True


def _write_opencv(path: Path, frames: Sequence[np.ndarray], fps: float, fourcc: str) -> bool:
    h, w = frames[0].shape[:2]
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*fourcc), float(fps), (w, h))
    if not vw.isOpened():
        vw.release()
        return False
    for f in frames:
        vw.write(cv2.cvtColor(np.asarray(f, np.uint8), cv2.COLOR_RGB2BGR))
    vw.release()
    return True


def _frames_in(path: Path) -> int:
    cap = cv2.VideoCapture(str(path))
    n = 0
    while cap.read()[0]:
        n += 1
    cap.release()
    return n


def write_video(path: str | Path, frames: Sequence[np.ndarray], fps: float,
                codecs: Sequence[str] = CODECS) -> str:
    """Write RGB frames (H, W, 3) uint8 as an MP4; returns the codec (FourCC) used.

    Each codec is tried in order (VP9 through PyAV first, then OpenCV's writer); one
    counts when the file is written and reads back with every frame. Raises RuntimeError
    when none works.
    """
    path = Path(path)
    for fourcc in codecs:
        if fourcc == "vp09" and _write_vp9(path, frames, fps) and _frames_in(path) == len(frames):
            return fourcc
        if _write_opencv(path, frames, fps, fourcc) and _frames_in(path) == len(frames):
            return fourcc
    raise RuntimeError(f"no MP4 codec of {list(codecs)} could write {path}")


def overlay_video(avatar: Avatar, images: Sequence[np.ndarray], path: str | Path,
                  alpha: float = 0.55, max_side: int = 720,
                  progress: Callable[[float], None] | None = None) -> str:
    """Write `overlay_frames` to path at avatar.fps; returns the codec used."""
    frames = overlay_frames(avatar, images, alpha, max_side, progress)
    return write_video(path, frames, avatar.fps)


def people_overlay_frames(avatars: Sequence[Avatar], images: Sequence[np.ndarray],
                          alpha: float = 0.55, max_side: int = 720,
                          progress: Callable[[float], None] | None = None
                          ) -> list[np.ndarray]:
    """Everyone's fit drawn over every sampled frame, each person in their colour
    (`PERSON_COLORS`), the nearer body in front where they overlap.

    avatars: the people of one video (one camera); images: the sampled frames (H, W, 3)
    uint8 RGB. Returns N images (h, w, 3) uint8 RGB."""
    cam = avatars[0].camera
    scale = min(1.0, max_side / max(cam.width, cam.height))
    rcam = cam.scaled(scale) if scale < 1.0 else cam
    frame_of = [{int(i): t for t, i in enumerate(av.sample_indices)} for av in avatars]
    out = []
    for i, img in enumerate(images):
        img = np.asarray(img)
        if scale < 1.0:
            img = cv2.resize(img, (rcam.width, rcam.height), interpolation=cv2.INTER_AREA)
        blend = img.astype(np.float32)
        depth = np.full(blend.shape[:2], np.inf, np.float32)
        for k, av in enumerate(avatars):
            t = frame_of[k].get(i)
            if t is None:
                continue
            v = av.posed(t)
            frags = rasterize(v, av.faces, rcam, cull_backfaces=True)
            n = interpolate_vertex(frags, av.faces, vertex_normals(v, av.faces))
            to_cam = rcam.center - v.mean(0)
            light = to_cam / np.linalg.norm(to_cam) + np.array([0.0, 0.0, 0.6])
            shade = lambert(frags, n, rcam, light, ambient=0.35, two_sided=False)
            near = frags.mask & (frags.depth < depth)
            depth[near] = frags.depth[near]
            fit = shade[..., None] * np.asarray(PERSON_COLORS[k % len(PERSON_COLORS)],
                                                np.float32)
            blend[near] = (1.0 - alpha) * img[near] + alpha * fit[near]
        out.append(np.clip(np.rint(blend), 0, 255).astype(np.uint8))
        if progress is not None:
            progress((i + 1) / len(images))
    return out


def turntable_cameras(vertices: np.ndarray, height: int = 768,
                      fov_y_deg: float = 30.0) -> list[Camera]:
    """Front (-Y), side (+X, the body's left) and back (+Y) cameras framing the mesh.

    vertices: (V, 3) metres, anny world (Z up). Each view is (height / 2) x height pixels.
    """
    v = np.asarray(vertices, np.float64)
    lo, hi = v.min(0), v.max(0)
    centre = 0.5 * (lo + hi)
    half = 0.5 * max(hi[2] - lo[2], 2.0 * max(hi[0] - lo[0], hi[1] - lo[1])) * 1.08
    dist = half / np.tan(np.radians(fov_y_deg) / 2.0) + 0.5 * max(hi[1] - lo[1], hi[0] - lo[0])
    width = height // 2
    return [look_at_camera(centre + dist * np.asarray(d), centre, width, height, fov_y_deg)
            for d in ((0.0, -1.0, 0.0), (1.0, 0.0, 0.0), (0.0, 1.0, 0.0))]


def render_textured(vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray,
                    face_uv: np.ndarray, texture: np.ndarray | None, camera: Camera,
                    background: Sequence[float] = (236.0, 236.0, 236.0),
                    ambient: float = 0.45) -> np.ndarray:
    """The mesh with its texture (grey without one), Lambert-lit from the camera side and
    above: (H, W, 3) uint8 RGB. vertices: (V, 3) metres; uv: (U, 2) v up; face_uv: (F, 3);
    texture: (S, S, 3) uint8 in the baked convention (row 0 is v = 1)."""
    frags = rasterize(vertices, faces, camera)
    if texture is None:
        albedo = np.full(frags.face_id.shape + (3,), 180.0, np.float32)
    else:
        albedo = shade_texture(frags, np.asarray(uv)[np.asarray(face_uv)], texture, v_up=True)
    n = interpolate_vertex(frags, faces, vertex_normals(vertices, faces))
    to_cam = camera.center - np.asarray(vertices, np.float64).mean(0)
    light = to_cam / np.linalg.norm(to_cam) + np.array([0.3, 0.0, 0.8])
    lit = albedo * lambert(frags, n, camera, light, ambient, two_sided=False)[..., None]
    img = np.where(frags.mask[..., None], lit, np.asarray(background, np.float32))
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)


FACE_ZOOM = 2.0  # the face panel's magnification over the turntable's views
# an action moves the face's vertices by millimetres; anny's actions also move the rest
# of the body by float noise (below 1e-5 m), which must not pull the panel's centre down
FACE_MOVE_M = 1e-4


def turntable(avatar: Avatar, height: int = 768) -> np.ndarray:
    """Front, side and back views of the textured rest pose + D side by side:
    (height, 3 * (height // 2), 3) uint8 RGB. An avatar with a face of its own (a parts
    job's, with ``expressions``) gets a fourth view: the face from the front at
    `FACE_ZOOM` times the others' scale, (height, 4 * (height // 2), 3)."""
    v = avatar.clothed_rest
    cams = turntable_cameras(v, height)
    face = face_camera(avatar, cams[0])
    if face is not None:
        cams.append(face)
    views = [render_textured(v, avatar.faces, avatar.uv, avatar.face_uv, avatar.texture, c)
             for c in cams]
    return np.concatenate(views, axis=1)


def face_camera(avatar: Avatar, front: Camera) -> Camera | None:
    """The turntable's face view: from the front, aimed at the vertices the facial actions
    move (by over `FACE_MOVE_M`), `FACE_ZOOM` times nearer than the `front` view; None for
    an avatar without expressions."""
    if avatar.expressions is None:
        return None
    v = avatar.clothed_rest
    moved = np.abs(avatar.expressions.deltas).max(axis=(0, 2)) > FACE_MOVE_M
    if not moved.any():
        return None
    centre = v[moved].mean(0).astype(np.float64)
    dist = np.linalg.norm(front.center - v.mean(0)) / FACE_ZOOM
    return look_at_camera(centre + dist * np.array([0.0, -1.0, 0.0]), centre,
                          front.width, front.height, 30.0)


def write_png(path: str | Path, image: np.ndarray) -> Path:
    """Write an RGB (H, W, 3) uint8 image as PNG; returns the path."""
    path = Path(path)
    if not cv2.imwrite(str(path), cv2.cvtColor(np.asarray(image, np.uint8), cv2.COLOR_RGB2BGR)):
        raise RuntimeError(f"cannot write {path}")
    return path
