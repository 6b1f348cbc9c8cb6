"""``skinfree view``: an interactive 3D viewer of garment sequences in the browser (viser): the scene.

Columns side by side along x: ground truth (when known) | the sequence asked for | each ``--compare``
sequence, each with its body and its label over it. A timeline slider and a play button scrub through the
frames; predictions are coloured by their per-vertex distance to the ground truth (millimetres, one colour
scale for every column and frame, shown as a legend), and the body can be switched off.

What a user points the viewer at is read in :mod:`skinfree.viz.viewer_inputs` (``resolve_inputs``), the
server, its port check and the playback thread live in :mod:`skinfree.viz.viewer_server`; the names callers
use (``build_viewer``, ``resolve_inputs``, ``serve``, ``Viewer``, ``DEFAULT_HOST`` / ``DEFAULT_PORT``) are all
importable from here.

Geometry is in metres, z up (the sequence format's world frame); errors are shown in millimetres.
The viser client is served from the installed package: nothing is downloaded at run time.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass
from typing import Any, Sequence

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.viz.colormap import error_colors, nice_max
from skinfree.viz.sequence import GarmentSequence
from skinfree.viz.viewer_inputs import clip_sequence, resolve_inputs  # noqa: F401  (callers import them here)
from skinfree.viz.viewer_server import (  # noqa: F401  (check_port_free, serve: callers import them here)
    DEFAULT_HOST,
    DEFAULT_PORT,
    Viewer,
    check_port_free,
    load_viser,
    quiet_viser,
    serve,
    start_server,
)

ERROR_BINS = 16  # colour levels of the error map (viser meshes take one colour each, see _ErrorMesh)
_GT_COLOR = (150, 150, 158)
_GARMENT_COLOR = (64, 115, 217)  # skinfree.viz.meshplot.GARMENT_COLOR in 0..255
_BODY_COLOR = (217, 184, 158)


# -- what is shown ------------------------------------------------------------------------------


@dataclass
class Column:
    """One garment shown side by side: its label, (T, N, 3) vertices in metres, faces, optional body and,
    for a prediction with ground truth, (T, N) per-vertex errors in millimetres."""

    key: str  # scene-node name of the column
    label: str
    vertices: np.ndarray
    faces: np.ndarray
    body_vertices: np.ndarray | None
    body_faces: np.ndarray | None
    errors_mm: np.ndarray | None = None
    is_ground_truth: bool = False


def _unique_labels(names: list[str]) -> list[str]:
    out: list[str] = []
    for n in names:
        lab, k = n, 2
        while lab in out:
            lab, k = f"{n} ({k})", k + 1
        out.append(lab)
    return out


def make_columns(sequence: GarmentSequence, compare: Sequence[GarmentSequence] = ()) -> list[Column]:
    """The columns for ``sequence`` and the ``compare`` sequences; checks that they can be compared.

    Every sequence must have the same number of frames and of garment vertices (predictions of one garment
    over one motion). The ground truth is ``sequence``'s, else the first compare sequence's that has one;
    two different ground truths (predictions of different clips) are refused. A sequence without a body is
    shown with the first body among the others.
    """
    seqs = [sequence, *compare]
    for s in seqs:
        if not isinstance(s, GarmentSequence):
            raise SkinfreeError(f"expected a GarmentSequence, got {type(s).__name__}")
    t, n = sequence.num_frames, sequence.num_vertices
    for s in compare:
        if s.num_vertices != n:
            raise SkinfreeError(f"cannot compare {s.name!r} ({s.num_vertices} garment vertices) with "
                                f"{sequence.name!r} ({n}): they must be the same garment")
        if s.num_frames != t:
            raise SkinfreeError(f"cannot compare {s.name!r} ({s.num_frames} frames) with {sequence.name!r} "
                                f"({t} frames): they must cover the same motion")
    gt_src = next((s for s in seqs if s.has_gt), None)
    for s in seqs:
        if s.has_gt and s is not gt_src and np.abs(s.gt_vertices - gt_src.gt_vertices).max() > 1e-4:
            raise SkinfreeError(f"{s.name!r} and {gt_src.name!r} have different ground truths: they are "
                                "predictions of different clips")
    body_src = next((s for s in seqs if s.has_body), None)

    def body(s: GarmentSequence) -> tuple[np.ndarray | None, np.ndarray | None]:
        b = s if s.has_body else body_src
        return (b.body_vertices, b.body_faces) if b is not None else (None, None)

    cols: list[Column] = []
    if gt_src is not None:
        cols.append(Column("ground_truth", "ground truth", gt_src.gt_vertices, gt_src.faces, *body(gt_src),
                           is_ground_truth=True))
    labels = _unique_labels([s.name for s in seqs])
    for i, (s, lab) in enumerate(zip(seqs, labels)):
        err = None
        if gt_src is not None:
            err = (np.linalg.norm(s.vertices - gt_src.gt_vertices, axis=-1) * 1000.0).astype(np.float32)
        cols.append(Column("prediction" if i == 0 else f"compare_{i}", lab, s.vertices, s.faces, *body(s),
                           errors_mm=err))
    return cols


def _face_bins(err_mm: np.ndarray, faces: np.ndarray, vmax_mm: float) -> np.ndarray:
    """(F,) colour level 0..ERROR_BINS-1 of each face: the mean error of its corners on 0..``vmax_mm``."""
    e = err_mm[faces].mean(axis=1)
    return np.clip((e / vmax_mm * ERROR_BINS).astype(np.int64), 0, ERROR_BINS - 1)


def _bin_colors(vmax_mm: float) -> list[tuple[int, int, int]]:
    """RGB 0..255 of each colour level: the error colour map at the middle of the level."""
    mids = (np.arange(ERROR_BINS) + 0.5) / ERROR_BINS * vmax_mm
    return [tuple(int(round(c * 255)) for c in rgb) for rgb in error_colors(mids, vmax_mm)]


def label_track(column: Column, top_z: float) -> np.ndarray:
    """(T, 3) positions of a column's label in the column's own frame, metres: over the middle of its garment
    at each frame, at height ``top_z``.

    The label follows its garment across the floor (a walk moves it) and stands at the garment's depth: a
    label in front of or behind it would be drawn off its column by the perspective.
    """
    mid = (column.vertices.min(axis=1) + column.vertices.max(axis=1)) / 2  # (T, 3) bounding-box centres
    return np.stack([mid[:, 0], mid[:, 1], np.full(len(mid), top_z)], axis=1).astype(np.float64)


def _submesh(vertices: np.ndarray, faces: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The vertices used by ``faces`` and the faces re-indexed onto them (sent instead of the whole mesh)."""
    used, inv = np.unique(faces.ravel(), return_inverse=True)
    return vertices[used], inv.reshape(-1, 3).astype(np.uint32)


def legend_html(vmax_mm: float) -> str:
    """A horizontal colour bar 0..``vmax_mm`` millimetres with three ticks (HTML for the viewer's panel)."""
    cols = _bin_colors(vmax_mm)
    stops = ", ".join(f"rgb{c} {100 * i / ERROR_BINS:.1f}% {100 * (i + 1) / ERROR_BINS:.1f}%"
                      for i, c in enumerate(cols))
    fmt = (lambda v: f"{v:.0f}") if vmax_mm >= 10 else (lambda v: f"{v:.1f}")
    ticks = "".join(f'<span>{fmt(v)}</span>' for v in (0.0, vmax_mm / 2, vmax_mm))
    return ('<div style="font-size:0.8em;padding:0 0.5em">'
            "<div>per-vertex error vs ground truth (mm)</div>"
            f'<div style="height:12px;border:1px solid #888;background:linear-gradient(to right, {stops})"></div>'
            f'<div style="display:flex;justify-content:space-between">{ticks}</div></div>')


class _ErrorMesh:
    """A garment coloured per face by error level: one viser mesh per level holding that level's faces.

    viser meshes take a single colour, so the error map is ``ERROR_BINS`` meshes whose face sets change
    with the frame; each is sent with only the vertices its faces use.
    """

    def __init__(self, scene, name: str, vertices: np.ndarray, faces: np.ndarray, err_mm: np.ndarray,
                 vmax_mm: float) -> None:
        self.faces, self.err, self.vmax = faces, err_mm, vmax_mm
        self.vertices = vertices
        self.handles = []
        bins = _face_bins(err_mm[0], faces, vmax_mm)
        for k, color in enumerate(_bin_colors(vmax_mm)):
            sel = faces[bins == k]
            v, f = _submesh(vertices[0], sel if len(sel) else faces[:1])
            self.handles.append(scene.add_mesh_simple(f"{name}/level_{k:02d}", v, f, color=color, side="double",
                                                      visible=bool(len(sel))))

    def show(self, t: int) -> None:
        bins = _face_bins(self.err[t], self.faces, self.vmax)
        for k, h in enumerate(self.handles):
            sel = self.faces[bins == k]
            if len(sel):
                h.vertices, h.faces = _submesh(self.vertices[t], sel)
            h.visible = bool(len(sel))



def build_viewer(
    sequence: GarmentSequence,
    compare: Sequence[GarmentSequence] = (),
    *,
    host: str = DEFAULT_HOST,
    port: int = DEFAULT_PORT,
    vmax_mm: float | None = None,
    title: str | None = None,
) -> Viewer:
    """Start a viser server showing ``sequence`` beside its ground truth and the ``compare`` sequences.

    Returns without blocking (the server and the playback run in daemon threads); the caller must
    :meth:`Viewer.close` it. ``port=0`` picks a free port (see ``Viewer.port``). ``vmax_mm`` fixes the top of
    the error colour scale (default: the largest error of every prediction and frame, rounded up to a readable
    number). Bad inputs and a port in use raise a one-line :class:`SkinfreeError` before anything starts.
    """
    cols = make_columns(sequence, compare)
    errs = [c.errors_mm for c in cols if c.errors_mm is not None]
    vmax = None
    if errs:
        vmax = float(vmax_mm) if vmax_mm is not None else nice_max(max(float(e.max()) for e in errs))
        if not (np.isfinite(vmax) and vmax > 0):
            raise SkinfreeError(f"--vmax-mm must be positive, got {vmax_mm}")
    server = start_server(host, port, title or "skinfree viewer")
    try:
        return _populate(server, cols, sequence.fps, vmax, host, title or sequence.name)
    except BaseException:
        with quiet_viser():
            server.stop()
        raise



def _layout(cols: list[Column]) -> tuple[np.ndarray, np.ndarray, float, list[float]]:
    """(3,) low and high corners of everything shown in any frame (metres), the step between columns along
    x, and each column's x offset (the row centred on x = 0)."""
    # columns a body-width apart along x, so that nothing overlaps in any frame
    allv = [c.vertices for c in cols] + [c.body_vertices for c in cols if c.body_vertices is not None]
    lo = np.min([v.reshape(-1, 3).min(0) for v in allv], axis=0)
    hi = np.max([v.reshape(-1, 3).max(0) for v in allv], axis=0)
    step = float(hi[0] - lo[0]) * 1.2 + 0.1
    offsets = [(i - (len(cols) - 1) / 2) * step - float(lo[0] + hi[0]) / 2 for i in range(len(cols))]
    return lo, hi, step, offsets


class _Scene:
    """The scene nodes of the columns (garment or error levels, body, label) and what a frame sends them."""

    def __init__(self, sc, cols: list[Column], offsets: list[float], lo: np.ndarray, hi: np.ndarray,
                 vmax: float | None) -> None:
        self.names: list[str] = []
        self.garments: list[tuple[Any, Column]] = []
        self.bodies: list[tuple[Any, np.ndarray]] = []
        self.error_meshes: list[_ErrorMesh] = []
        self.error_groups: list[Any] = []
        self.labels: list[tuple[Any, np.ndarray]] = []
        for c, x in zip(cols, offsets):
            self._add_column(sc, c, x, float(hi[2]) + 0.08, vmax)

    def _add_column(self, sc, c: Column, x: float, label_z: float, vmax: float | None) -> None:
        root = f"/{c.key}"
        sc.add_frame(root, show_axes=False, position=(x, 0.0, 0.0))
        color = _GT_COLOR if c.is_ground_truth else _GARMENT_COLOR
        g = sc.add_mesh_simple(f"{root}/garment", c.vertices[0], c.faces, color=color, side="double",
                               visible=c.errors_mm is None)
        self.garments.append((g, c))
        self.names.append(f"{root}/garment")
        if c.errors_mm is not None:
            self.error_groups.append(sc.add_frame(f"{root}/error", show_axes=False))
            self.error_meshes.append(_ErrorMesh(sc, f"{root}/error", c.vertices, c.faces, c.errors_mm, vmax))
            self.names += [f"{root}/error/level_{k:02d}" for k in range(ERROR_BINS)]
        if c.body_vertices is not None:
            b = sc.add_mesh_simple(f"{root}/body", c.body_vertices[0], c.body_faces, color=_BODY_COLOR)
            self.bodies.append((b, c.body_vertices))
            self.names.append(f"{root}/body")
        track = label_track(c, label_z)
        self.labels.append((sc.add_label(f"{root}/label", c.label, position=tuple(track[0]),
                                         anchor="bottom-center"), track))

    def show(self, t: int, colour: bool, body: bool) -> None:
        """Send frame ``t`` to what is visible (a toggle re-shows the frame for what it reveals)."""
        for g, c in self.garments:
            if c.errors_mm is None or not colour:
                g.vertices = c.vertices[t]
        for em in self.error_meshes if colour else ():
            em.show(t)
        for b, bv in self.bodies if body else ():
            b.vertices = bv[t]
        for lab, track in self.labels:
            lab.position = tuple(track[t])

    def set_colouring(self, on: bool) -> None:
        for g, c in self.garments:
            if c.errors_mm is not None:
                g.visible = not on
        for grp in self.error_groups:
            grp.visible = on

    def set_body_visible(self, on: bool) -> None:
        for b, _bv in self.bodies:
            b.visible = on


def _add_floor_and_camera(server, num_cols: int, lo: np.ndarray, hi: np.ndarray, step: float) -> None:
    size, center = hi - lo, (lo + hi) / 2
    server.scene.add_grid("/floor", width=step * num_cols + 1.0, height=float(size[1]) + 1.0, cell_size=0.1,
                          section_size=0.5, position=(0.0, float(center[1]), float(lo[2])))
    # from the front (bodies face -y), far enough for the whole row at viser's default field of view
    extent = (num_cols - 1) * step + float(size[0])
    dist = 0.8 * max(float(size[2]), extent) + 0.3
    server.initial_camera.look_at = (0.0, float(center[1]), float(center[2]))
    server.initial_camera.position = (0.0, float(center[1]) - dist, float(center[2]) + 0.1 * dist)


def _add_controls(gui, title: str, t_frames: int, fps: float, has_body: bool, vmax: float | None) -> dict:
    """The panel: title, frame slider, play button, fps, body and colour switches, legend and error table."""
    controls = {}
    gui.add_markdown(f"**{title}** — {t_frames} frames at {fps:g} fps")
    controls["frame"] = gui.add_slider("frame", min=0, max=max(t_frames - 1, 1), step=1, initial_value=0,
                                       disabled=t_frames == 1)
    controls["play"] = gui.add_button("Play", icon=load_viser().Icon.PLAYER_PLAY)
    controls["fps"] = gui.add_number("fps", initial_value=float(fps), min=0.1, max=240.0, step=1.0)
    controls["body"] = gui.add_checkbox("body", initial_value=True, disabled=not has_body)
    controls["error"] = gui.add_checkbox("error colours", initial_value=vmax is not None, disabled=vmax is None)
    controls["stats"] = None
    if vmax is not None:
        gui.add_html(legend_html(vmax))
        controls["stats"] = gui.add_markdown("")
    return controls


def _stats_table(cols: list[Column], t: int) -> str:
    """Markdown: RMSE and max error (mm) of each prediction at frame ``t``."""
    rows = [f"| {c.label} | {float(np.sqrt(np.mean(c.errors_mm[t] ** 2))):.1f} | "
            f"{float(c.errors_mm[t].max()):.1f} |" for c in cols if c.errors_mm is not None]
    return f"| frame {t} | RMSE mm | max mm |\n|---|---|---|\n" + "\n".join(rows)


def _populate(server, cols: list[Column], fps: float, vmax: float | None, host: str, title: str) -> Viewer:
    t_frames = cols[0].vertices.shape[0]
    lo, hi, step, offsets = _layout(cols)
    server.scene.set_up_direction("+z")
    server.gui.configure_theme(show_share_button=False)  # sharing goes through an outside relay
    scene = _Scene(server.scene, cols, offsets, lo, hi, vmax)
    _add_floor_and_camera(server, len(cols), lo, hi, step)
    gui = _add_controls(server.gui, title, t_frames, fps, bool(scene.bodies), vmax)
    lock = threading.Lock()
    state = {"t": 0}

    def show(t: int) -> None:
        # only what is visible is sent: a toggle re-shows the frame for what it reveals
        t = min(max(int(t), 0), t_frames - 1)
        with lock, server.atomic():
            state["t"] = t
            scene.show(t, colour=bool(gui["error"].value), body=bool(gui["body"].value))
            if gui["stats"] is not None:
                gui["stats"].content = _stats_table(cols, t)

    def toggle_colouring(_) -> None:
        show(state["t"])
        with server.atomic():
            scene.set_colouring(bool(gui["error"].value))

    def toggle_body(_) -> None:
        show(state["t"])
        with server.atomic():
            scene.set_body_visible(bool(gui["body"].value))

    v = Viewer(server, cols, scene.names, t_frames, float(fps), vmax, host, server.get_port(),
               _gui={k: gui[k] for k in ("frame", "play", "fps", "body", "error")})
    gui["frame"].on_update(lambda _: show(gui["frame"].value))
    gui["play"].on_click(lambda _: v.pause() if v.playing else v.play())
    gui["body"].on_update(toggle_body)
    gui["error"].on_update(toggle_colouring)
    show(0)
    v._player = threading.Thread(target=v._run_player, name="skinfree-viewer-player", daemon=True)
    v._player.start()
    return v
