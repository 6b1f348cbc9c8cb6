"""``skinfree view``: the viser scene, a real headless Chromium rendering it, and one-line errors for bad input."""

from __future__ import annotations

import contextlib
import io
import json
import os
import shutil
import signal
import socket
import subprocess
import sys
import time
import urllib.request
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pytest
import trimesh

from skinfree.errors import SkinfreeError
from skinfree.viz.sequence import GarmentSequence
from skinfree.viz.viewer import ERROR_BINS, build_viewer, resolve_inputs

REPO = Path(__file__).resolve().parent.parent
CHROMIUM = shutil.which("chromium") or "/usr/bin/chromium"
CHROMEDRIVER = shutil.which("chromedriver") or "/usr/bin/chromedriver"
T = 4
WALK = 0.4


def _sequences() -> tuple[GarmentSequence, GarmentSequence]:
    """A small 'garment' (icosphere, 162 vertices) over T frames with ground truth and a box 'body' that walk
    towards the camera (-y, WALK metres a frame); and a compare sequence further from the truth."""
    m = trimesh.creation.icosphere(subdivisions=2, radius=0.2)
    v = np.stack([m.vertices + [0.0, -WALK * t, 1.2 + 0.03 * t] for t in range(T)]).astype(np.float32)
    gt = v + np.random.default_rng(0).normal(0.0, 0.004, v.shape).astype(np.float32)
    box = trimesh.creation.box(extents=(0.3, 0.2, 0.9))
    bv = np.stack([box.vertices + [0.0, -WALK * t, 0.75 + 0.03 * t] for t in range(T)]).astype(np.float32)
    ours = GarmentSequence(v, m.faces, 30.0, gt, bv, box.faces, name="ours")
    other = GarmentSequence(gt + (gt - gt.mean(1, keepdims=True)) * 0.08, m.faces, 30.0, gt, name="baseline")
    return ours, other


def _listening_socket() -> socket.socket:
    s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    s.bind(("127.0.0.1", 0))
    s.listen(1)
    return s


def _one_line(e: pytest.ExceptionInfo) -> str:
    msg = str(e.value)
    assert msg and "\n" not in msg, msg
    return msg


@contextlib.contextmanager
def _browser(url: str, timeout: float = 60.0) -> Iterator[Any]:
    """Headless Chromium (software WebGL) showing ``url``, handed over once the 3D view shows saturated
    (garment / error) colours or at ``timeout``."""
    from selenium import webdriver
    from selenium.webdriver.chrome.options import Options
    from selenium.webdriver.chrome.service import Service
    from selenium.webdriver.common.by import By
    from selenium.webdriver.support.ui import WebDriverWait

    opts = Options()
    opts.binary_location = CHROMIUM
    for arg in ("--headless=new", "--no-sandbox", "--disable-dev-shm-usage", "--window-size=1200,800",
                "--use-angle=swiftshader", "--enable-unsafe-swiftshader", "--ignore-gpu-blocklist",
                "--no-first-run", "--disable-extensions"):
        opts.add_argument(arg)
    driver = webdriver.Chrome(options=opts, service=Service(CHROMEDRIVER))
    try:
        driver.set_page_load_timeout(timeout)
        driver.get(url)
        WebDriverWait(driver, timeout).until(lambda d: d.find_elements(By.TAG_NAME, "canvas"))
        end = time.monotonic() + timeout
        while _saturated_fraction(_scene_region(_grab(driver))) <= 0.01 and time.monotonic() < end:
            time.sleep(0.5)
        yield driver
    finally:
        driver.quit()


def _grab(driver) -> np.ndarray:
    """(H, W, 3) uint8 screenshot of the page."""
    from PIL import Image

    return np.asarray(Image.open(io.BytesIO(driver.get_screenshot_as_png())).convert("RGB"))


def _settled(driver, timeout: float = 30.0, still: int = 4) -> np.ndarray:
    """A screenshot once ``still`` in a row, half a second apart, are the same (the meshes and their shadows have
    all arrived: software WebGL can hold one frame for a second and then refine the shading)."""
    last, same, end = _grab(driver), 1, time.monotonic() + timeout
    while time.monotonic() < end:
        time.sleep(0.5)
        img = _grab(driver)
        same = same + 1 if not _changes(img, last).any() else 1
        if same >= still:
            return img
        last = img
    return last


def _changes(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(H, W) pixels that differ between two screenshots, outside viser's control panel (right) and its
    software-rendering notice (top left), which are no part of the 3D view."""
    h, w = a.shape[:2]
    diff = np.abs(a.astype(np.int16) - b.astype(np.int16)).max(-1) > 40
    diff[:, int(0.7 * w) :] = False
    diff[: int(0.2 * h), : int(0.27 * w)] = False
    return diff


def _drawn_at(driver, handles: list, timeout: float = 60.0) -> np.ndarray:
    """The (W,) screen columns (x pixels) where ``handles`` are drawn: what vanishes when they are hidden.
    Their visibility is given back, and the page waited for until it shows them again."""

    def wait(before: np.ndarray, until) -> np.ndarray:
        end = time.monotonic() + timeout
        while True:
            diff = _changes(_grab(driver), before)
            if until(diff) or time.monotonic() > end:
                return diff
            time.sleep(0.3)

    before = _settled(driver)
    was = [h.visible for h in handles]
    for h in handles:
        h.visible = False
    try:
        gone = wait(before, lambda d: d.sum() > 20)
    finally:
        for h, v in zip(handles, was):
            h.visible = v
    left = wait(before, lambda d: d.sum() <= 5)
    # software WebGL may shade a few scattered edge pixels differently once a node came back (434 of the
    # screenshot's 788,400 here): those are left out of what vanished, and must stay under 0.1 %
    assert left.sum() <= 0.001 * left.size, f"{left.sum()} pixels still differ after the hidden nodes were shown again"
    gone = gone & ~left
    assert gone.sum() > 20, "nothing vanished but the pixels that differ anyway"
    return gone.any(axis=0)


def _screenshot(url: str, timeout: float = 60.0) -> np.ndarray:
    """(H, W, 3) uint8 screenshot of ``url`` in headless Chromium, taken as :func:`_browser` hands it over."""
    with _browser(url, timeout) as driver:
        return _grab(driver)


def _scene_region(img: np.ndarray) -> np.ndarray:
    """The middle of the page, where the meshes are: left of viser's control panel, below its notices."""
    h, w = img.shape[:2]
    return img[int(0.25 * h) : int(0.85 * h), int(0.3 * w) : int(0.68 * w)]


def _saturated_fraction(img: np.ndarray) -> float:
    """Fraction of strongly coloured pixels (the blue garment, the error colours); white, greys and text
    are not."""
    rgb = img.astype(np.int16)
    return float(np.mean(rgb.max(-1) - rgb.min(-1) > 80))


@pytest.mark.slow
def test_viewer_scene_and_headless_chromium():
    if not (os.path.exists(CHROMIUM) and os.path.exists(CHROMEDRIVER)):
        why = "needs Debian's chromium and chromium-driver (apt-get install chromium chromium-driver)"
        if os.environ.get("CI"):  # .ci/run installs them: in CI this test runs, never skips
            pytest.fail(why)
        pytest.skip(why)
    ours, other = _sequences()
    viewer = build_viewer(ours, [other], port=0)
    try:
        assert viewer.port > 0 and viewer.url.startswith("http://127.0.0.1:")
        levels = [f"/{c}/error/level_{k:02d}" for c in ("prediction", "compare_1") for k in range(ERROR_BINS)]
        expected = {"/ground_truth/garment", "/ground_truth/body", "/prediction/garment", "/prediction/body",
                    "/compare_1/garment", "/compare_1/body", *levels}
        assert set(viewer.mesh_names) == expected
        nodes = viewer.server.scene._handle_from_node_name  # what the server really holds
        assert expected <= set(nodes)
        assert [c.label for c in viewer.columns] == ["ground truth", "ours", "baseline"]
        assert viewer.vmax_mm is not None and viewer.vmax_mm >= float(viewer.columns[2].errors_mm.max())

        viewer.set_frame(T - 1)
        assert np.allclose(nodes["/ground_truth/garment"].vertices, ours.gt_vertices[T - 1])
        assert np.allclose(nodes["/prediction/body"].vertices, ours.body_vertices[T - 1])
        # the compare sequence has no body of its own: it is shown with ours
        assert np.allclose(nodes["/compare_1/body"].vertices, ours.body_vertices[T - 1])
        # the error levels of a frame together hold every face, each on vertices of that frame
        shown = [nodes[n] for n in levels[:ERROR_BINS] if nodes[n].visible]
        assert sum(len(h.faces) for h in shown) == len(ours.faces)
        assert all(np.isin(h.vertices, ours.vertices[T - 1]).all() for h in shown)
        viewer._gui["error"].value = False  # plain colours: the uncoloured garment, at the current frame
        assert nodes["/prediction/garment"].visible and not nodes["/prediction/error"].visible
        assert np.allclose(nodes["/prediction/garment"].vertices, ours.vertices[T - 1])
        viewer._gui["error"].value = True
        viewer._gui["body"].value = False
        assert not nodes["/ground_truth/body"].visible
        viewer._gui["body"].value = True
        viewer.play()
        time.sleep(0.3)
        viewer.pause()
        assert viewer.frame in range(T)
        # each column's label stands over its garment and follows it as it walks
        for t in (T - 1, 0):
            viewer.set_frame(t)
            for key, c in zip(("ground_truth", "prediction", "compare_1"), viewer.columns):
                x, y, _ = nodes[f"/{key}/label"].position
                mid = (c.vertices[t].min(0) + c.vertices[t].max(0)) / 2
                np.testing.assert_allclose((x, y), mid[:2], atol=1e-6)

        with _browser(viewer.url) as driver:
            img = _grab(driver)
            region = _scene_region(img)
            assert img.std() > 10 and len(np.unique(img.reshape(-1, 3), axis=0)) > 50, "blank page"
            assert _saturated_fraction(region) > 0.01, "the 3D view shows no garment"
            # where the page draws each label and each column (hidden one at a time, what vanishes): every
            # label's middle lies within its own column, left to right as the columns are
            spans, label_x = [], []
            for key in ("ground_truth", "prediction", "compare_1"):
                meshes = [nodes[n] for n in (f"/{key}/garment", f"/{key}/error", f"/{key}/body") if n in nodes]
                cols = np.flatnonzero(_drawn_at(driver, meshes))
                assert len(cols), f"column {key} is not drawn"
                spans.append((int(cols.min()), int(cols.max())))
                xs = np.flatnonzero(_drawn_at(driver, [nodes[f"/{key}/label"]]))
                assert len(xs), f"the label of {key} is not drawn"
                label_x.append(float(xs.min() + xs.max()) / 2)
            assert label_x == sorted(label_x) and min(np.diff(label_x)) > 20, (label_x, spans)
            for (lo, hi), x, key in zip(spans, label_x, ("ground_truth", "prediction", "compare_1")):
                assert lo <= x <= hi, f"the label of {key} is drawn at x={x:.0f}, its column spans {lo}..{hi}"
    finally:
        viewer.close()


def test_a_lone_prediction_has_no_error_colours():
    ours, _ = _sequences()
    alone = GarmentSequence(ours.vertices, ours.faces, 30.0, name="alone")
    viewer = build_viewer(alone, port=0)
    try:
        assert viewer.mesh_names == ["/prediction/garment"] and viewer.vmax_mm is None
        viewer.set_frame(T - 1)
        assert np.allclose(viewer.server.scene._handle_from_node_name["/prediction/garment"].vertices,
                           ours.vertices[T - 1])
        with pytest.raises(SkinfreeError, match="outside"):
            viewer.set_frame(T)
    finally:
        viewer.close()
    viewer.close()  # idempotent


def test_port_in_use_is_one_line_error():
    ours, _ = _sequences()
    s = _listening_socket()
    try:
        with pytest.raises(SkinfreeError) as e:
            build_viewer(ours, port=s.getsockname()[1])
        assert "in use" in _one_line(e) and "--port" in str(e.value)
    finally:
        s.close()


def test_mismatched_sequences_are_one_line_errors():
    ours, other = _sequences()
    fewer = GarmentSequence(ours.vertices[:, :100], ours.faces[np.all(ours.faces < 100, axis=1)], 30.0, name="small")
    with pytest.raises(SkinfreeError) as e:
        build_viewer(ours, [fewer], port=0)
    assert "100 garment vertices" in _one_line(e)
    short = GarmentSequence(other.vertices[:2], other.faces, 30.0, name="short")
    with pytest.raises(SkinfreeError) as e:
        build_viewer(ours, [short], port=0)
    assert "2 frames" in _one_line(e)
    moved = GarmentSequence(other.vertices, other.faces, 30.0, other.gt_vertices + 0.05, name="moved")
    with pytest.raises(SkinfreeError) as e:
        build_viewer(ours, [moved], port=0)
    assert "different ground truths" in _one_line(e)


def test_inputs_a_user_points_at(tmp_path):
    ours, other = _sequences()
    pred = tmp_path / "pred"
    a = ours.save(pred / "a.npz")
    seq, comp = resolve_inputs(pred)  # a predict --out folder holding one sequence
    assert seq.name == "ours" and comp == []
    other.save(pred / "b.npz")
    with pytest.raises(SkinfreeError, match="pick one with --clip") as e:
        resolve_inputs(pred)
    _one_line(e)
    seq, comp = resolve_inputs(pred, [str(pred / "b.npz")], clip="a")
    assert seq.name == "ours" and [c.name for c in comp] == ["baseline"]
    for bad, why in ((tmp_path / "nope.npz", "does not exist"), (tmp_path / "x.txt", "not a sequence file")):
        if bad.suffix == ".txt":
            bad.write_text("hello")
        with pytest.raises(SkinfreeError, match=why) as e:
            resolve_inputs(bad)
        _one_line(e)
    np.savez(tmp_path / "other.npz", vertices=np.zeros((2, 3, 3)))
    with pytest.raises(SkinfreeError, match="not a skinfree sequence") as e:
        resolve_inputs(a, [str(tmp_path / "other.npz")])
    _one_line(e)
    run = tmp_path / "run"
    run.mkdir()
    (run / "dataset.json").write_text("{}")
    (run / "config.json").write_text("{}")
    with pytest.raises(SkinfreeError, match="is a training run: predict a sequence first"):
        resolve_inputs(run)


def test_evaluation_folder(tmp_path, monkeypatch):
    """An evaluation (metrics.json + cached predictions): ground truth and body from the dataset clip, ours
    beside the clip's best baseline; a demo folder holding it in report/ and one cached prediction work too."""
    from skinfree.eval.methods import prediction_path
    from skinfree.viz import viewer_inputs

    ours, other = _sequences()
    clip = GarmentSequence(ours.gt_vertices, ours.faces, 30.0, None, ours.body_vertices, ours.body_faces, name="c1")
    monkeypatch.setattr(viewer_inputs, "clip_sequence", lambda data, cid: clip)
    data = tmp_path / "demo" / "data"
    data.mkdir(parents=True)
    (data / "manifest.json").write_text("{}")
    report = tmp_path / "demo" / "report"
    for label, v in (("skinfree (ours)", ours.vertices), ("lbs", other.vertices), ("mlp", other.vertices * 1.1)):
        path = prediction_path(report, label, "c1")
        path.parent.mkdir(parents=True)
        np.savez(path, vertices=v)
    methods = [{"label": "skinfree (ours)", "kind": "ours", "role": "ours", "path": str(tmp_path / "nope")},
               {"label": "lbs", "kind": "baseline", "role": "lbs", "path": "x"},
               {"label": "mlp", "kind": "baseline", "role": "mlp3d", "path": "y"}]
    clips = {"c1": {"template": "t", "skinfree (ours)": {"rmse_mm": 5.0}, "lbs": {"rmse_mm": 9.0},
                    "mlp": {"rmse_mm": 20.0}}}
    (report / "metrics.json").write_text(json.dumps({"methods": methods, "clips": clips}))

    seq, comp = resolve_inputs(tmp_path / "demo")  # demo layout: report/ and data/ side by side
    assert seq.name == "skinfree (ours)" and [c.name for c in comp] == ["lbs"]
    assert np.allclose(seq.gt_vertices, ours.gt_vertices) and seq.has_body
    seq, comp = resolve_inputs(report, ["mlp", "lbs"], clip="c1")
    assert [c.name for c in comp] == ["mlp", "lbs"]
    seq, comp = resolve_inputs(report / "predictions" / "lbs" / "c1.npz")
    assert seq.name == "lbs" and [c.name for c in comp] == ["skinfree (ours)"]
    for kw, why in (({"clip": "c9"}, "no clip 'c9'"), ({"method": "gcn"}, "no method 'gcn'"),
                    ({"compare": ["gcn"]}, "neither a file nor a method")):
        compare = kw.pop("compare", ())
        with pytest.raises(SkinfreeError, match=why) as e:
            resolve_inputs(report, compare, **kw)
        _one_line(e)
    moved = data.rename(tmp_path / "elsewhere")
    with pytest.raises(SkinfreeError, match="--data DATASET"):
        resolve_inputs(report)
    assert resolve_inputs(report, data=moved)[0].has_gt
    (report / "metrics.json").write_text(json.dumps({"methods": methods, "clips": clips, "dataset": str(moved)}))
    assert resolve_inputs(report)[0].has_gt  # as skinfree evaluate records it


def test_cli_refuses_bad_input_in_one_line(tmp_path, capsys):
    from skinfree.cli import main

    ours, other = _sequences()
    a = ours.save(tmp_path / "a.npz")
    b = GarmentSequence(other.vertices[:2], other.faces, 30.0, name="short").save(tmp_path / "b.npz")
    s = _listening_socket()
    try:
        busy = str(s.getsockname()[1])
        for args, why in (([str(tmp_path / "none.npz")], "does not exist"),
                          ([str(a), "--compare", str(b)], "2 frames"),
                          ([str(a), "--port", busy], "in use")):
            capsys.readouterr()
            assert main(["view", *args]) == 2
            err = capsys.readouterr().err
            assert err.startswith("error: ") and err.count("\n") == 1 and why in err, err
    finally:
        s.close()


@pytest.mark.slow
def test_cli_serves_until_ctrl_c(tmp_path):
    a = _sequences()[0].save(tmp_path / "a.npz")
    # faulthandler: a server that does not stop is aborted below and shows where each thread was
    env = {**os.environ, "PYTHONPATH": str(REPO / "src"), "OMP_NUM_THREADS": "1", "PYTHONFAULTHANDLER": "1"}
    cmd = [sys.executable, "-m", "skinfree.cli", "view"]
    # Ctrl-C as a terminal sends it: a suite started in the background (`make test &`) hands its children
    # SIGINT ignored, and Python then installs no KeyboardInterrupt for it
    p = subprocess.Popen(cmd + [str(a), "--port", "0"], stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True,
                         env=env, preexec_fn=lambda: signal.signal(signal.SIGINT, signal.SIG_DFL))
    try:
        import select

        ready, _, _ = select.select([p.stdout], [], [], 120.0)  # never hang the suite on a stuck server
        assert ready, "skinfree view printed no address within 120 s"
        line = p.stdout.readline()
        assert line.startswith("viewer: http://127.0.0.1:"), (line, p.stderr.read() if p.poll() is not None else "")
        url = line.split()[1]
        with urllib.request.urlopen(url, timeout=30) as r:
            assert r.status == 200 and b"<html" in r.read(2000).lower()
        p.send_signal(signal.SIGINT)
        try:
            out, err = p.communicate(timeout=90)
        except subprocess.TimeoutExpired:
            p.send_signal(signal.SIGABRT)
            out, err = p.communicate(timeout=30)
            raise AssertionError(f"skinfree view did not stop within 90 s of Ctrl-C; its threads:\n{err[-6000:]}")
    finally:
        if p.poll() is None:
            p.kill()
    assert p.returncode == 0, err
    assert "viewer stopped" in out and "Traceback" not in err, (out, err)
