"""``skinfree view``: an interactive 3D viewer of garment sequences in the browser (viser).

Columns side by side along x: ground truth (when known) | the sequence asked for | each ``--compare``
sequence, each with its body. A timeline slider and a play button scrub through the frames; predictions are
coloured by their per-vertex distance to the ground truth (millimetres, one colour scale for every column
and frame, shown as a legend), and the body can be switched off.

Inputs a user points at (all resolved and checked before a server starts):

* a sequence file ``.npz`` written by ``skinfree predict`` (:class:`~skinfree.viz.sequence.GarmentSequence`);
* a folder holding such files (``skinfree predict --out``; ``--clip NAME`` picks one of several);
* an evaluation folder (``skinfree evaluate --out``: ``metrics.json`` + ``predictions/``), or a
  ``skinfree demo`` / ``skinfree benchmark`` folder holding one in ``report/``; the ground truth and the body
  come from the evaluation's dataset clip, ``--clip`` picks the clip, ``--method`` the main method and
  ``--compare`` names other methods by label (default: the clip's best other method);
* one cached prediction of an evaluation, ``REPORT/predictions/LABEL/CLIP.npz``.

Geometry is in metres, z up (the sequence format's world frame); errors are shown in millimetres.
The viser client is served from the installed package: nothing is downloaded at run time.
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import TYPE_CHECKING, Any, Iterator, Sequence

import numpy as np

from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.io import load_npz, read_json
from skinfree.viz.colormap import error_colors, nice_max
from skinfree.viz.sequence import SEQUENCE_FORMAT, GarmentSequence

if TYPE_CHECKING:
    import viser

DEFAULT_HOST = "127.0.0.1"
DEFAULT_PORT = 8080
ERROR_BINS = 16  # colour levels of the error map (viser meshes take one colour each, see _ErrorMesh)
_GT_COLOR = (150, 150, 158)
_GARMENT_COLOR = (64, 115, 217)  # skinfree.viz.meshplot.GARMENT_COLOR in 0..255
_BODY_COLOR = (217, 184, 158)


def _viser():
    try:
        import viser
    except ImportError:
        raise SkinfreeError("the viewer needs viser: pip install 'skinfree[viewer]'") from None
    return viser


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


# -- the server -----------------------------------------------------------------------------------


def check_port_free(host: str, port: int) -> None:
    """Raise a one-line :class:`SkinfreeError` unless a server can listen on ``host``:``port``.

    viser itself moves on to the next free port silently; a user who asked for a port gets it or an error.
    """
    if not 0 <= int(port) <= 65535:
        raise SkinfreeError(f"--port must be 0..65535, got {port}")
    try:
        infos = socket.getaddrinfo(host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE)
    except socket.gaierror as e:
        raise SkinfreeError(f"cannot resolve --host {host!r} ({e.strerror})") from None
    if port == 0:
        return
    for family, kind, proto, _, addr in infos:
        with socket.socket(family, kind, proto) as s:
            s.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)  # as the server will: TIME_WAIT is no conflict
            if family == socket.AF_INET6:
                s.setsockopt(socket.IPPROTO_IPV6, socket.IPV6_V6ONLY, 1)
            try:
                s.bind(addr)
            except OSError as e:
                if e.errno == errno.EADDRINUSE:
                    raise SkinfreeError(f"port {port} on {host} is in use (another viewer?): pick another "
                                        "with --port") from None
                raise SkinfreeError(f"cannot listen on {host}:{port} ({e.strerror})") from None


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


@dataclass
class Viewer:
    """A running viewer: the viser server, the scene's mesh node names and the timeline.

    Build it with :func:`build_viewer` (returns at once; the server runs in background threads); call
    :meth:`close` when done. ``mesh_names`` are viser scene-node names such as ``/ground_truth/garment``,
    ``/prediction/garment``, ``/prediction/error/level_03``, ``/compare_1/body``.
    """

    server: "viser.ViserServer"
    columns: list[Column]
    mesh_names: list[str]
    num_frames: int
    fps: float
    vmax_mm: float | None
    host: str
    port: int
    _gui: dict = field(default_factory=dict)
    _stop: threading.Event = field(default_factory=threading.Event)
    _playing: threading.Event = field(default_factory=threading.Event)
    _player: threading.Thread | None = None

    @property
    def url(self) -> str:
        host = {"0.0.0.0": "localhost", "::": "localhost", "::1": "[::1]"}.get(self.host, self.host)
        return f"http://{host}:{self.port}/"

    @property
    def frame(self) -> int:
        return int(self._gui["frame"].value)

    def set_frame(self, t: int) -> None:
        """Show frame ``t`` (0-based) everywhere and move the slider there."""
        if not 0 <= t < self.num_frames:
            raise SkinfreeError(f"frame {t} is outside 0..{self.num_frames - 1}")
        self._gui["frame"].value = int(t)  # its callback updates the meshes

    def play(self) -> None:
        """Advance the timeline at ``fps`` (looping) until :meth:`pause`."""
        self._playing.set()
        b = self._gui["play"]
        b.label, b.icon = "Pause", _viser().Icon.PLAYER_PAUSE

    def pause(self) -> None:
        self._playing.clear()
        b = self._gui["play"]
        b.label, b.icon = "Play", _viser().Icon.PLAYER_PLAY

    @property
    def playing(self) -> bool:
        return self._playing.is_set()

    def _run_player(self) -> None:
        while not self._stop.is_set():
            fps = max(float(self._gui["fps"].value), 0.1)
            if self._playing.is_set() and self.num_frames > 1:
                self._gui["frame"].value = (self.frame + 1) % self.num_frames
            self._stop.wait(1.0 / fps)

    def close(self) -> None:
        """Stop playback and the server (idempotent)."""
        if self._stop.is_set():
            return
        self._stop.set()
        if self._player is not None:
            self._player.join(timeout=2.0)
        with _quiet():
            self.server.stop()


@contextlib.contextmanager
def _quiet() -> Iterator[None]:
    """Silence viser's own banner and goodbye (the viewer prints one line of its own)."""
    with open(os.devnull, "w") as null, contextlib.redirect_stdout(null):
        yield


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
    viser = _viser()
    check_port_free(host, port)
    try:
        with _quiet():
            server = viser.ViserServer(host=host, port=port, label=title or "skinfree viewer", verbose=False)
    except OSError as e:
        raise SkinfreeError(f"cannot start the viewer on {host}:{port} ({e.strerror or e})") from None
    if port != 0 and server.get_port() != port:  # taken between our check and viser's bind
        with _quiet():
            server.stop()
        raise SkinfreeError(f"port {port} on {host} is in use (another viewer?): pick another with --port")
    try:
        return _populate(server, cols, sequence.fps, vmax, host, title or sequence.name)
    except BaseException:
        with _quiet():
            server.stop()
        raise


def _populate(server, cols: list[Column], fps: float, vmax: float | None, host: str, title: str) -> Viewer:
    viser = _viser()
    t_frames = cols[0].vertices.shape[0]
    # columns a body-width apart along x, so that nothing overlaps in any frame
    allv = [c.vertices for c in cols] + [c.body_vertices for c in cols if c.body_vertices is not None]
    lo = np.min([v.reshape(-1, 3).min(0) for v in allv], axis=0)
    hi = np.max([v.reshape(-1, 3).max(0) for v in allv], axis=0)
    size = hi - lo
    step = float(size[0]) * 1.2 + 0.1
    offsets = [(i - (len(cols) - 1) / 2) * step - float(lo[0] + hi[0]) / 2 for i in range(len(cols))]

    sc, gui = server.scene, server.gui
    sc.set_up_direction("+z")
    gui.configure_theme(show_share_button=False)  # sharing goes through an outside relay
    names: list[str] = []
    garments: list[Any] = []
    bodies: list[tuple[Any, np.ndarray]] = []
    error_meshes: list[_ErrorMesh] = []
    error_groups: list[Any] = []
    for c, x in zip(cols, offsets):
        root = f"/{c.key}"
        sc.add_frame(root, show_axes=False, position=(x, 0.0, 0.0))
        color = _GT_COLOR if c.is_ground_truth else _GARMENT_COLOR
        g = sc.add_mesh_simple(f"{root}/garment", c.vertices[0], c.faces, color=color, side="double",
                               visible=c.errors_mm is None)
        garments.append((g, c))
        names.append(f"{root}/garment")
        if c.errors_mm is not None:
            error_groups.append(sc.add_frame(f"{root}/error", show_axes=False))
            em = _ErrorMesh(sc, f"{root}/error", c.vertices, c.faces, c.errors_mm, vmax)
            error_meshes.append(em)
            names += [f"{root}/error/level_{k:02d}" for k in range(ERROR_BINS)]
        if c.body_vertices is not None:
            b = sc.add_mesh_simple(f"{root}/body", c.body_vertices[0], c.body_faces, color=_BODY_COLOR)
            bodies.append((b, c.body_vertices))
            names.append(f"{root}/body")
        sc.add_label(f"{root}/label", c.label, position=(float(lo[0] + hi[0]) / 2, float(lo[1]), float(hi[2]) + 0.08),
                     anchor="bottom-center")
    center = (lo + hi) / 2
    width = step * len(cols)
    sc.add_grid("/floor", width=width + 1.0, height=float(size[1]) + 1.0, cell_size=0.1, section_size=0.5,
                position=(0.0, float(center[1]), float(lo[2])))
    # from the front (bodies face -y), far enough for the whole row at viser's default field of view
    extent = (len(cols) - 1) * step + float(size[0])
    dist = 0.8 * max(float(size[2]), extent) + 0.3
    server.initial_camera.look_at = (0.0, float(center[1]), float(center[2]))
    server.initial_camera.position = (0.0, float(center[1]) - dist, float(center[2]) + 0.1 * dist)

    gui.add_markdown(f"**{title}** — {t_frames} frames at {fps:g} fps")
    frame = gui.add_slider("frame", min=0, max=max(t_frames - 1, 1), step=1, initial_value=0,
                           disabled=t_frames == 1)
    play = gui.add_button("Play", icon=viser.Icon.PLAYER_PLAY)
    fps_in = gui.add_number("fps", initial_value=float(fps), min=0.1, max=240.0, step=1.0)
    show_body = gui.add_checkbox("body", initial_value=True, disabled=not bodies)
    show_err = gui.add_checkbox("error colours", initial_value=vmax is not None, disabled=vmax is None)
    stats = None
    if vmax is not None:
        gui.add_html(legend_html(vmax))
        stats = gui.add_markdown("")
    lock = threading.Lock()
    state = {"t": 0}

    def show(t: int) -> None:
        # only what is visible is sent: a toggle re-shows the frame for what it reveals
        t = min(max(int(t), 0), t_frames - 1)
        colour = bool(show_err.value)
        with lock, server.atomic():
            state["t"] = t
            for g, c in garments:
                if c.errors_mm is None or not colour:
                    g.vertices = c.vertices[t]
            for em in error_meshes if colour else ():
                em.show(t)
            for b, bv in bodies if show_body.value else ():
                b.vertices = bv[t]
            if stats is not None:
                rows = [f"| {c.label} | {float(np.sqrt(np.mean(c.errors_mm[t] ** 2))):.1f} | "
                        f"{float(c.errors_mm[t].max()):.1f} |" for c in cols if c.errors_mm is not None]
                stats.content = f"| frame {t} | RMSE mm | max mm |\n|---|---|---|\n" + "\n".join(rows)

    def toggle_colouring(_) -> None:
        on = bool(show_err.value)
        show(state["t"])
        with server.atomic():
            for g, c in garments:
                if c.errors_mm is not None:
                    g.visible = not on
            for grp in error_groups:
                grp.visible = on

    def toggle_body(_) -> None:
        show(state["t"])
        with server.atomic():
            for b, _bv in bodies:
                b.visible = bool(show_body.value)

    v = Viewer(server, cols, names, t_frames, float(fps), vmax, host, server.get_port(),
               _gui={"frame": frame, "play": play, "fps": fps_in, "body": show_body, "error": show_err})
    frame.on_update(lambda _: show(frame.value))
    play.on_click(lambda _: v.pause() if v.playing else v.play())
    show_body.on_update(toggle_body)
    show_err.on_update(toggle_colouring)
    show(0)
    v._player = threading.Thread(target=v._run_player, name="skinfree-viewer-player", daemon=True)
    v._player.start()
    return v


def serve(viewer: Viewer, *, quiet: bool = False) -> int:
    """Block until Ctrl-C, then stop the server; returns 0."""
    if not quiet:
        print(f"viewer: {viewer.url}  ({len(viewer.columns)} columns, {viewer.num_frames} frames; Ctrl-C stops it)",
              flush=True)
    try:
        while True:
            time.sleep(0.5)
    except KeyboardInterrupt:
        if not quiet:
            print("viewer stopped", flush=True)
    finally:
        viewer.close()
    return 0


# -- what the user points at -----------------------------------------------------------------------


def _find_eval_dir(p: Path) -> Path | None:
    """The evaluation folder ``p`` is (or holds as ``report/``, as ``skinfree demo``/``benchmark`` write)."""
    for d in (p, p / "report"):
        if (d / "metrics.json").is_file() and (d / "predictions").is_dir():
            return d
    return None


def _is_prediction_cache(path: Path) -> bool:
    """``REPORT/predictions/LABEL/CLIP.npz``: a prediction cached by ``skinfree evaluate``."""
    return path.suffix == ".npz" and path.parent.parent.name == "predictions" and \
        _find_eval_dir(path.parent.parent.parent) is not None


def _load_sequence_file(path: Path) -> GarmentSequence:
    if not path.exists():
        raise SkinfreeError(f"{path} does not exist")
    if path.suffix != ".npz":
        raise SkinfreeError(f"{path} is not a sequence file (.npz written by skinfree predict)")
    return GarmentSequence.load(path)


def _sequences_in(folder: Path) -> list[Path]:
    out = []
    for f in sorted(folder.glob("*.npz")):
        try:
            z = load_npz(f)
        except SkinfreeError:
            continue
        if "format" in z and str(z["format"]) == SEQUENCE_FORMAT:
            out.append(f)
    return out


def _pick_in_folder(folder: Path, clip: str | None) -> Path:
    files = _sequences_in(folder)
    if clip is not None:
        hit = [f for f in files if f.stem == clip]
        if not hit:
            raise SkinfreeError(f"{folder} has no sequence {clip!r} (has: {', '.join(f.stem for f in files) or 'none'})")
        return hit[0]
    if not files:
        if (folder / "dataset.json").exists() and (folder / "config.json").exists():
            raise SkinfreeError(f"{folder} is a training run: predict a sequence first (skinfree predict --run "
                                f"{folder} --motion CLIP --out DIR) and view DIR")
        if (folder / "manifest.json").exists():
            raise SkinfreeError(f"{folder} is a dataset: view a prediction of one of its clips (skinfree predict) "
                                "or an evaluation on it (skinfree evaluate --out DIR)")
        raise SkinfreeError(f"{folder} holds no sequence file (skinfree predict) and no evaluation (skinfree evaluate)")
    if len(files) > 1:
        raise SkinfreeError(f"{folder} holds {len(files)} sequences: pick one with --clip "
                            f"({', '.join(f.stem for f in files)})")
    return files[0]


def clip_sequence(data: Path, cid: str) -> GarmentSequence:
    """The simulated clip ``cid`` of dataset ``data`` (ground truth + posed body) as a sequence."""
    ds = GarmentDataset(data)
    if cid not in ds.planned_clips:
        raise SkinfreeError(f"dataset {data} has no clip {cid!r}: is it the evaluated dataset?")
    return GarmentSequence.from_clip(ds, cid)


class _Evaluation:
    """An evaluation folder: its methods, clips, cached predictions and the dataset they were made on."""

    def __init__(self, root: Path, data: Path | None) -> None:
        self.root = root
        try:
            self.results = read_json(root / "metrics.json")
            self.labels = [m["label"] for m in self.results["methods"]]
            self.clips = list(self.results["clips"])
        except (KeyError, TypeError, ValueError) as e:
            raise SkinfreeError(f"{root / 'metrics.json'} is not a skinfree evaluation ({e})") from None
        self.methods = {m["label"]: m for m in self.results["methods"]}
        self.data = self._dataset(data)

    def _dataset(self, data: Path | None) -> Path:
        tries = [data] if data is not None else []
        if data is None:
            if self.results.get("dataset"):
                tries.append(Path(self.results["dataset"]))
            tries.append(self.root.parent / "data")  # skinfree demo / benchmark layout
            for m in self.methods.values():
                if m.get("kind") == "ours" and (Path(m["path"]) / "dataset.json").exists():
                    tries.append(Path(read_json(Path(m["path"]) / "dataset.json")["dataset"]))
        for d in tries:
            if (d / "manifest.json").exists():
                return d
        if data is not None:
            raise SkinfreeError(f"--data {data} is not a skinfree dataset (no manifest.json)")
        raise SkinfreeError(f"cannot find the dataset evaluated in {self.root}: name it with --data DATASET")

    def label_of(self, name: str) -> str | None:
        # eval.methods pulls in fusion and the networks; `skinfree --help` imports this module for its defaults
        from skinfree.eval.methods import safe_label

        for lab in self.labels:
            if name in (lab, safe_label(lab)):
                return lab
        return None

    def clip_id(self, clip: str | None) -> str:
        if clip is None:
            if not self.clips:
                raise SkinfreeError(f"{self.root} evaluated no clip")
            return self.clips[0]
        if clip not in self.clips:
            raise SkinfreeError(f"{self.root} has no clip {clip!r} (has: {', '.join(self.clips)})")
        return clip

    def sequences(self, cid: str, labels: list[str]) -> list[GarmentSequence]:
        from skinfree.eval.methods import prediction_path  # see label_of

        clip = clip_sequence(self.data, cid)
        out = []
        for lab in labels:
            p = prediction_path(self.root, lab, cid)
            v = load_npz(p).get("vertices")
            if v is None or v.shape != clip.vertices.shape:
                raise SkinfreeError(f"{p} holds {None if v is None else v.shape}, but clip {cid} of {self.data} "
                                    f"is {clip.vertices.shape}: is --data the evaluated dataset?")
            out.append(GarmentSequence(v, clip.faces, clip.fps, clip.vertices, clip.body_vertices, clip.body_faces,
                                       name=lab))
        return out

    def default_method(self) -> str:
        ours = [lab for lab in self.labels if self.methods[lab].get("role") == "ours"]
        return (ours or self.labels)[0]

    def best_other(self, cid: str, main: str) -> list[str]:
        row = self.results["clips"][cid]
        others = [lab for lab in self.labels if lab != main and isinstance(row.get(lab), dict)]
        return [min(others, key=lambda lab: row[lab]["rmse_mm"])] if others else []


def resolve_inputs(
    target: str | Path,
    compare: Sequence[str] = (),
    *,
    clip: str | None = None,
    method: str | None = None,
    data: str | Path | None = None,
) -> tuple[GarmentSequence, list[GarmentSequence]]:
    """The main sequence and the compare sequences for what a user pointed at (see the module docstring).

    Raises a one-line :class:`SkinfreeError` for a missing file, a file of the wrong format, an unknown clip
    or method, or a folder that holds nothing to show.
    """
    p = Path(target)
    data = Path(data) if data is not None else None
    if not p.exists():
        raise SkinfreeError(f"{p} does not exist")
    ev_dir = _find_eval_dir(p) if p.is_dir() else None
    if p.is_file() and _is_prediction_cache(p):
        ev_dir = _find_eval_dir(p.parent.parent.parent)
        clip = clip or p.stem
        method = method or p.parent.name
    if ev_dir is not None:
        ev = _Evaluation(ev_dir, data)
        cid = ev.clip_id(clip)
        main = ev.default_method() if method is None else ev.label_of(method)
        if main is None:
            raise SkinfreeError(f"{ev_dir} has no method {method!r} (has: {', '.join(ev.labels)})")
        labels, files = [], []
        for c in compare:
            lab = ev.label_of(c)
            if lab is not None:
                labels.append(lab)
            elif Path(c).exists():
                files.append(Path(c))
            else:
                raise SkinfreeError(f"--compare {c!r} is neither a file nor a method of {ev_dir} "
                                    f"(methods: {', '.join(ev.labels)})")
        if not compare:
            labels = ev.best_other(cid, main)
        seqs = ev.sequences(cid, [main, *labels])
        return seqs[0], seqs[1:] + [_compare_file(f, seqs[0], None) for f in files]
    if p.is_dir():
        p = _pick_in_folder(p, clip)
    seq = _load_sequence_file(p)
    return seq, [_compare_file(Path(c), seq, clip) for c in compare]


def _compare_file(p: Path, main: GarmentSequence, clip: str | None) -> GarmentSequence:
    """A ``--compare`` path: a sequence file or folder, or an evaluation's cached prediction (its vertices
    are shown on the main sequence's faces and body)."""
    if not p.exists():
        raise SkinfreeError(f"--compare {p} does not exist")
    if p.is_dir():
        p = _pick_in_folder(p, clip)
    if _is_prediction_cache(p):
        v = load_npz(p).get("vertices")
        if v is None or v.ndim != 3:
            raise SkinfreeError(f"{p} is not a cached prediction (no (T, N, 3) vertices)")
        if v.shape[1] != main.num_vertices or v.shape[0] != main.num_frames:
            raise SkinfreeError(f"cannot compare {p} ({v.shape[0]} frames of {v.shape[1]} vertices) with "
                                f"{main.name!r} ({main.num_frames} frames of {main.num_vertices})")
        return GarmentSequence(v, main.faces, main.fps, body_vertices=main.body_vertices, body_faces=main.body_faces,
                               name=p.parent.name)
    return _load_sequence_file(p)
