"""Side-by-side videos of a garment sequence: ground truth | prediction | error colour map (MP4 or GIF)."""

from __future__ import annotations

import os
from pathlib import Path
from typing import Iterator, Sequence

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.io import atomic_path
from skinfree.viz.colormap import DEFAULT_CMAP, _font, colorbar_image, draw_text, error_colors, nice_max
from skinfree.viz.meshplot import BODY_COLOR, GARMENT_COLOR, VIEWS
from skinfree.viz.sequence import GarmentSequence
from skinfree.viz.zbuffer import OrthoView

VIDEO_FORMATS = ("mp4", "gif")
_HEADER = 22
_FOOTER = 20
_BAR_W = 64
_ERR_BODY = (0.82, 0.82, 0.82)  # grey body so that the error colours stand out


def _round_up(x: int, m: int) -> int:
    return -(-x // m) * m


def _check(seq: GarmentSequence, views: Sequence[str], size: tuple[int, int]) -> tuple[int, int]:
    if not isinstance(seq, GarmentSequence):
        raise SkinfreeError(f"expected a GarmentSequence, got {type(seq).__name__}")
    bad = [v for v in views if v not in VIEWS]
    if not views or bad:
        raise SkinfreeError(f"unknown view(s) {bad} (known: {sorted(VIEWS)})")
    try:
        w, h = (int(s) for s in size)
    except (TypeError, ValueError):
        raise SkinfreeError(f"size must be (width, height) in pixels, got {size!r}") from None
    if not (16 <= w <= 4096 and 16 <= h <= 4096):
        raise SkinfreeError(f"panel size must be 16..4096 pixels each way, got {w}x{h}")
    return w, h


def render_comparison_frames(
    seq: GarmentSequence,
    views: Sequence[str] = ("front",),
    size: tuple[int, int] = (320, 480),
    vmax_mm: float | None = None,
    cmap: str = DEFAULT_CMAP,
    frame_offset: int = 0,
    clip_frames: int | None = None,
) -> Iterator[np.ndarray]:
    """Yield one (H, W, 3) uint8 picture per frame of ``seq``.

    ``frame_offset`` / ``clip_frames`` label the pictures of a sequence cut out of a longer clip.

    With ground truth: panels ground truth | prediction | error (per-vertex distance, mm, on a colour scale
    fixed across the clip, 0..``vmax_mm``; default: the clip's largest error rounded up), one row per view,
    colour bar on the right. Without ground truth (a simulated clip, or a prediction with nothing to compare
    with): the sequence alone, titled with its name, one panel per view. The body is
    drawn when the sequence has one. ``size`` is one panel's (width, height) in pixels; H and W are padded
    to multiples of 16 (what H.264 encoders want).
    """
    pw, ph = _check(seq, views, size)
    gt = seq.has_gt
    err = seq.errors_mm() if gt else None
    if gt:
        vmax = float(vmax_mm) if vmax_mm is not None else nice_max(float(err.max()))
        if not (np.isfinite(vmax) and vmax > 0):
            raise SkinfreeError(f"vmax_mm must be positive, got {vmax_mm}")
    titles = ["ground truth", "prediction", "error"] if gt else [seq.name]
    ncol = len(titles)
    grid_w, grid_h = ncol * pw + (_BAR_W if gt else 0), len(views) * ph
    W, H = _round_up(grid_w, 16), _round_up(_HEADER + grid_h + _FOOTER, 16)

    # Framing fixed over the clip, shared by every panel of a view, so nothing jumps between frames.
    pts = [seq.vertices] + ([seq.gt_vertices] if gt else []) + ([seq.body_vertices] if seq.has_body else [])
    cams = [OrthoView(v, *OrthoView.bounds(v, pts), height=ph, width=pw) for v in views]

    from PIL import Image, ImageDraw

    font = _font(13)
    static = Image.new("RGB", (W, H), (255, 255, 255))
    draw = ImageDraw.Draw(static)
    for c, title in enumerate(titles):
        draw_text(draw, (c * pw + pw / 2, _HEADER / 2), title + (" (mm)" if title == "error" else ""), font, "mm")
    static = np.asarray(static).copy()
    if gt:
        bar = colorbar_image(vmax, grid_h, _BAR_W, cmap, label="")
        static[_HEADER : _HEADER + grid_h, ncol * pw : ncol * pw + _BAR_W] = bar

    t_total = seq.num_frames
    for k in range(t_total):
        img = static.copy()
        for r, cam in enumerate(cams):
            y0 = _HEADER + r * ph
            body = cam.raster(seq.body_vertices[k], seq.body_faces, cull_back=True) if seq.has_body else None
            pred = cam.raster(seq.vertices[k], seq.faces)

            def panel(garment, gcol, bcol, amb):
                layers = [(garment, gcol)] + ([(body, bcol)] if body is not None else [])
                return cam.render(layers, ambient=[amb, 0.3][: len(layers)])

            if gt:
                gt_r = cam.raster(seq.gt_vertices[k], seq.faces)
                img[y0 : y0 + ph, 0:pw] = panel(gt_r, GARMENT_COLOR, BODY_COLOR, 0.3)
                img[y0 : y0 + ph, pw : 2 * pw] = panel(pred, GARMENT_COLOR, BODY_COLOR, 0.3)
                img[y0 : y0 + ph, 2 * pw : 3 * pw] = panel(pred, error_colors(err[k], vmax, cmap), _ERR_BODY, 0.55)
            else:
                img[y0 : y0 + ph, 0:pw] = panel(pred, GARMENT_COLOR, BODY_COLOR, 0.3)
        text = (f"{seq.name}   " if gt else "") + f"frame {k + 1 + frame_offset}/{clip_frames or t_total}   " \
               f"t = {(k + frame_offset) / seq.fps:.2f} s"
        if gt:
            text += f"   error mean {err[k].mean():.1f} mm, max {err[k].max():.1f} mm"
        pil = Image.fromarray(img)
        draw_text(ImageDraw.Draw(pil), (6, _HEADER + grid_h + _FOOTER / 2), text, font, "lm")
        yield np.asarray(pil)


def render_comparison_video(
    seq: GarmentSequence,
    path: str | os.PathLike,
    fps: float | None = None,
    views: Sequence[str] = ("front",),
    size: tuple[int, int] = (320, 480),
    vmax_mm: float | None = None,
    cmap: str = DEFAULT_CMAP,
    progress: bool = False,
) -> Path:
    """Write the frames of :func:`render_comparison_frames` to ``path`` (``.mp4`` or ``.gif``), atomically.

    Args:
        seq: the sequence; without ground truth only the prediction is drawn.
        path: output file; its suffix picks the format (MP4: H.264 through imageio-ffmpeg; GIF: Pillow).
        fps: playback rate (default: the sequence's).
        views, size, vmax_mm, cmap: see :func:`render_comparison_frames`.
        progress: show a progress bar.

    Returns the path written. Raises :class:`SkinfreeError` for an unknown suffix or missing encoder.
    """
    path = Path(path)
    fmt = path.suffix.lower().lstrip(".")
    if fmt not in VIDEO_FORMATS:
        raise SkinfreeError(f"video file must end in .mp4 or .gif, got {path.name!r}")
    try:
        fps = float(seq.fps if fps is None else fps)
    except (TypeError, ValueError):
        raise SkinfreeError(f"fps must be a number, got {fps!r}") from None
    if not (np.isfinite(fps) and fps > 0):
        raise SkinfreeError(f"fps must be positive, got {fps}")
    _check(seq, views, size)
    frames = render_comparison_frames(seq, views, size, vmax_mm, cmap)
    if progress:
        from tqdm import tqdm

        frames = tqdm(frames, total=seq.num_frames, desc=f"video {path.name}", unit="frame")
    if fmt == "mp4":
        try:
            import imageio.v2 as imageio
            import imageio_ffmpeg  # noqa: F401
        except ImportError:
            raise SkinfreeError(
                "writing .mp4 needs the imageio-ffmpeg package (pip install imageio-ffmpeg); or write a .gif"
            ) from None
        with atomic_path(path) as tmp:
            writer = imageio.get_writer(
                tmp, format="FFMPEG", mode="I", fps=fps, codec="libx264", pixelformat="yuv420p",
                macro_block_size=16, ffmpeg_log_level="error",
            )
            try:
                for frame in frames:
                    writer.append_data(frame)
            finally:
                writer.close()
    else:
        from PIL import Image

        # A fast octree palette per frame: Pillow's default (median cut) costs ~0.15 s a frame.
        it = (
            Image.fromarray(f).quantize(256, method=Image.Quantize.FASTOCTREE, dither=Image.Dither.NONE)
            for f in frames
        )
        first = next(it)
        with atomic_path(path) as tmp:
            # Pillow takes the other frames from a generator, keeping only palette images in memory.
            first.save(tmp, format="GIF", save_all=True, append_images=it, duration=1000.0 / fps, loop=0)
    return path
