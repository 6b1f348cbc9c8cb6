import math

import numpy as np
import pytest
import torch
import trimesh
from scipy.spatial.distance import directed_hausdorff

from skinfree.errors import SkinfreeError
from skinfree.eval.metrics import hausdorff, penetration, rmse, rmse_clip, sted


def test_rmse_hand_computed():
    gt = np.zeros((2, 2, 3))
    pred = gt.copy()
    pred[0, 0] = [0.003, 0.004, 0.0]  # 5 mm
    pred[1, 0] = [0.001, 0.0, 0.0]  # 1 mm
    pred[1, 1] = [0.0, 0.0, -0.001]  # 1 mm
    np.testing.assert_allclose(rmse(pred, gt), [math.sqrt(25 / 2), 1.0], rtol=1e-12)
    assert rmse_clip(pred, gt) == pytest.approx(math.sqrt(27 / 4), rel=1e-12)
    # torch input gives the same
    np.testing.assert_allclose(rmse(torch.tensor(pred), torch.tensor(gt)), rmse(pred, gt))


def test_hausdorff_hand_computed():
    gt = np.array([[[0, 0, 0], [1, 0, 0]]], float)
    pred = np.array([[[0, 0, 0], [0, 2, 0]]], float)
    # pred->gt: (0,2,0) is 2 m from its nearest gt vertex; gt->pred: (1,0,0) is 1 m away
    np.testing.assert_allclose(hausdorff(pred, gt), [2000.0])
    np.testing.assert_allclose(hausdorff(gt, pred), [2000.0])


def test_hausdorff_matches_scipy():
    rng = np.random.default_rng(0)
    gt = rng.normal(size=(3, 200, 3))
    pred = gt + 0.05 * rng.normal(size=gt.shape)
    pred[1, 7] += 10.0  # one outlier, far from every gt vertex
    ref = [max(directed_hausdorff(pred[t], gt[t])[0], directed_hausdorff(gt[t], pred[t])[0]) * 1000 for t in range(3)]
    np.testing.assert_allclose(hausdorff(pred, gt), ref, rtol=1e-10)
    assert hausdorff(pred, gt)[1] > 5000  # the outlier dominates frame 1


def _path():
    # vertices 0-1-2 on the x axis; gt edge lengths 1 and 2, predicted 2 and 2
    gt = np.array([[[0, 0, 0], [1, 0, 0], [3, 0, 0]]], float)
    pred = np.array([[[0, 0, 0], [2, 0, 0], [4, 0, 0]]], float)
    return pred, gt, np.array([[0, 1], [1, 2]])


def test_sted_spatial_hand_computed():
    pred, gt, edges = _path()
    # ed = (1, 0), weights (1, 2): vertex 1 sees both -> avg 1/3, var (4/9 + 2*1/9)/3 = 2/9; ends see one edge
    parts = sted(pred, gt, edges=edges, return_parts=True)
    assert parts["spatial"] == pytest.approx(math.sqrt(2) / 3 / 3, rel=1e-12)
    assert parts["temporal"] == 0.0
    assert parts["sted"] == pytest.approx(parts["spatial"])
    # two rings: every vertex sees both edges
    assert sted(pred, gt, edges=edges, width=2) == pytest.approx(math.sqrt(2) / 3, rel=1e-12)


def test_sted_temporal_hand_computed():
    pred, gt, edges = _path()
    gt2 = np.concatenate([gt, gt])  # still
    pred2 = np.concatenate([pred, pred + [0, 2, 0]])  # rigid 2 m move: no spatial change
    parts = sted(pred2, gt2, edges=edges, return_parts=True, dt=1.0, c=0.2)
    # tau = mean gt edge length = 1.5; tl_gt = 1.5, tl_pred = sqrt(4 + 2.25) = 2.5 -> ted = 2/3 for every vertex
    assert parts["temporal"] == pytest.approx(2 / 3, rel=1e-12)
    s = math.sqrt(2) / 9
    assert parts["spatial"] == pytest.approx(s, rel=1e-12)
    assert parts["sted"] == pytest.approx(math.sqrt(s**2 + 0.04 * 4 / 9), rel=1e-12)


def test_sted_invariant_to_rigid_motion_and_scale_but_not_to_noise():
    m = trimesh.creation.icosphere(subdivisions=2)
    gt = np.asarray(m.vertices)[None].repeat(2, 0)
    angle = 0.7
    rot = np.array([[math.cos(angle), -math.sin(angle), 0], [math.sin(angle), math.cos(angle), 0], [0, 0, 1]])
    pred = 1.3 * gt @ rot.T + [0.1, 0.2, 0.3]
    parts = sted(pred, gt, faces=m.faces, return_parts=True)
    assert parts["spatial"] < 1e-12
    noisy = gt + 0.01 * np.random.default_rng(1).normal(size=gt.shape)
    assert sted(noisy, gt, faces=m.faces) > 0.01


def test_penetration_hand_computed():
    box = trimesh.creation.box(extents=(1, 1, 1))  # centred cube, half-width 0.5 m
    bv = np.stack([box.vertices, box.vertices + [10, 0, 0]])
    g = np.array([[0, 0, 0], [0.4, 0, 0], [0.7, 0, 0], [0, 0, 2]], float)
    res = penetration(np.stack([g, g]), bv, box.faces)
    np.testing.assert_allclose(res.fraction, [0.5, 0.0])
    np.testing.assert_allclose(res.mean_depth_mm, [300.0, 0.0], atol=1e-3)
    np.testing.assert_allclose(res.max_depth_mm, [500.0, 0.0], atol=1e-3)


def test_bad_input_is_a_clear_error():
    a = np.zeros((2, 5, 3))
    with pytest.raises(SkinfreeError, match="differ in shape"):
        rmse(a, np.zeros((2, 4, 3)))
    b = a.copy()
    b[1, 2, 0] = np.nan
    with pytest.raises(SkinfreeError, match=r"frame\(s\) \[1\]"):
        rmse(b, a)
    with pytest.raises(SkinfreeError, match="exactly one"):
        sted(a, a)
    with pytest.raises(SkinfreeError):
        hausdorff(np.zeros((2, 5)), a)


def test_report_breaks_figures_down_by_procedural_and_mocap_clips(tmp_path):
    from pathlib import Path
    from types import SimpleNamespace

    from skinfree.eval.evaluate import clip_source
    from skinfree.eval.methods import Method
    from skinfree.viz.report import write_report

    planned = {"t__s0__walk_07": {"kind": "walk"}, "t__s0__131_01_walk@2-4": {"kind": "mocap"},
               "t__s0__mine@0-2": {"kind": "file"}}
    assert [clip_source(planned[c]) for c in planned] == ["procedural", "mocap", "mocap"]
    row = lambda r: {"rmse_mm": r, "hausdorff_mm": 2 * r, "sted": 0.01, "inside_pct": 0.0}  # noqa: E731
    results = {"clips": {
        "t__s0__walk_07": {"garment_type": "tshirt", "ours": row(3.0)},
        "t__s0__131_01_walk@2-4": {"garment_type": "tshirt", "ours": row(7.0)},
        "t__s0__mine@0-2": {"garment_type": "tshirt", "ours": row(9.0)},
    }}
    ds = SimpleNamespace(root=Path("d"), planned_clips=planned)
    md = write_report(results, ds, tmp_path, [Method("ours", "ours", tmp_path, "ours")], images=False).read_text()
    proc = md.split("procedural test clips (1)")[1].split("##")[0]
    mocap = md.split("motion-capture test clips (2)")[1].split("##")[0]
    assert "3.00" in proc and "7.00" not in proc
    assert "8.00" in mocap  # mean of 7 and 9
