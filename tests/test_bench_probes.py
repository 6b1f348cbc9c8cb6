"""The research probes of experiments/: what they compute, on the tiny dataset (and the speed benchmarks' CPU label)."""

import math
import re
import sys
from pathlib import Path

import pytest
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))
sys.path.insert(0, str(REPO / "experiments"))

from generalisation import Probe, clip_group, variant_of  # noqa: E402


def test_clip_groups_keep_a_kind_together_and_split_the_gait_seeds():
    ids = ["skirt__s0__walk_00", "skirt__s0__walk_01", "skirt__s0__gait_00", "skirt__s0__gait_03",
           "skirt__s0__gait_04", "skirt__s0__01_01_jumps@4-5.967", "skirt__s0__dance_07_a135",
           "skirt__s0__humanoid3d_walk@0-1.967"]
    assert [clip_group(c) for c in ids] == ["walk", "walk", "gait0", "gait0", "gait1", "cmu", "dance", "deepmimic"]


def test_variant_clips_keep_their_source_group_and_name_their_variant():
    ids = ["skirt__s0__humanoid3d_walk@0-1.967", "skirt__s0__humanoid3d_walk~mirror@0-1.967",
           "skirt__s0__humanoid3d_run~mirror~speed0.8@0-1.967", "skirt__s0__131_01_walk~speed0.8@4-6",
           "skirt__s0__gait_03"]
    assert [clip_group(c) for c in ids] == ["deepmimic", "deepmimic", "deepmimic", "cmu", "gait0"]
    assert [variant_of(c) for c in ids] == ["", "~mirror", "~mirror~speed0.8", "~speed0.8", ""]


def test_image_errors_of_the_probes_on_known_images():
    """``generalisation.image_error`` and ``error_budget._img_err``: mean distance (mm) or angle (degrees) over the
    chosen pixels only; ``error_budget._boundary``: the silhouette pixels with an outside 4-neighbour."""
    from error_budget import _boundary, _img_err
    from generalisation import image_error

    gt = torch.zeros(2, 1, 3, 4, 4)
    pred = gt.clone()
    pred[0, 0, 0] = 0.003  # 3 mm along x on every pixel of frame 0
    pred[1, 0, :, 0, 0] = torch.tensor([0.0, 0.004, 0.0])  # 4 mm at one pixel of frame 1
    pix = torch.zeros(1, 4, 4, dtype=torch.bool)
    pix[0, 0, :2] = True
    assert image_error(pred, gt, pix, 1000.0).tolist() == pytest.approx([3.0, 2.0])
    assert _img_err(pred, gt, pix[:, None], "pos") == pytest.approx((1.0 + 1.0 + 4 / 3 + 0.0) / 4)  # L1 / 3 axes
    n_gt = torch.zeros(1, 1, 3, 2, 2)
    n_gt[:, :, 2] = 1.0
    n_pred = n_gt.clone()
    n_pred[0, 0, :, 0, 0] = torch.tensor([1.0, 0.0, 1.0])  # 45 degrees off, not unit length
    assert _img_err(n_pred, n_gt, torch.ones(1, 1, 2, 2, dtype=torch.bool), "nrm") == pytest.approx(45 / 4)
    mask = torch.zeros(1, 1, 5, 5)
    mask[..., 1:4, 1:4] = 1.0
    ring = _boundary(mask)[0, 0]
    assert int(ring.sum()) == 8 and not ring[2, 2] and ring[1, 1] and not ring[0, 0]


def test_energy_sheet_and_repeatability_rmse():
    """``sim_energy.sheet``: an n x n vertical sheet hanging from z = 1 m, 2 (n-1)^2 triangles of consistent
    orientation; ``sim_repeatability.frame_rmse``: per-frame vertex RMSE in mm."""
    import numpy as np
    from sim_energy import sheet
    from sim_repeatability import frame_rmse

    v, f = sheet(4, 0.3)
    assert v.shape == (16, 3) and f.shape == (18, 3) and f.min() == 0 and f.max() == 15
    assert v[:, 2].max() == pytest.approx(1.0) and v[:, 2].min() == pytest.approx(0.7) and np.all(v[:, 1] == 0)
    normals_y = np.cross(v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 0]])[:, 1]
    assert np.all(normals_y > 0) or np.all(normals_y < 0)  # one side of the sheet faces one way
    a = np.zeros((3, 5, 3))
    b = a.copy()
    b[1] += [0.003, 0.004, 0.0]  # every vertex 5 mm off in frame 1
    b[2, 0] = [0.0, 0.0, 0.01]  # one of five vertices 10 mm off in frame 2
    assert frame_rmse(a, b) == pytest.approx([0.0, 5.0, np.sqrt(100 / 5)])


@pytest.mark.slow
def test_generalisation_probes_compute_the_bases_test_error(tiny_dataset_dir):
    """The base's error is reproduced by each probe that refits it on the same frames; the height quarters hold the
    whole error; a clip the base has seen is predicted better than from training alone."""
    p = Probe(tiny_dataset_dir, "tshirt")
    full = p.summary(p.full)
    again = p.summary(p.error(p.train, p.test))  # the same fit again, to float32 rounding
    assert 0 < full["all"] < 1000 and all(again[k] == pytest.approx(v, rel=1e-6) for k, v in full.items() if v)
    for kind, quarters in p.where().items():
        assert len(quarters) == 4 and math.isclose(sum(s for _, s in quarters), 100.0, rel_tol=1e-9), kind
        assert all(m >= 0 for m, _ in quarters)
    lags = p.lag_sets(validate=True)
    default = tuple(p.cfg.history_lags())
    assert next(iter(lags)) == default and lags[default]["test"]["all"] == pytest.approx(full["all"], rel=1e-6)
    assert () in lags and all(0 < r["test"]["all"] < 1000 for r in lags.values())
    if len({clip_group(c) for c in p.tr["clip"]}) < 2:  # one training clip: nothing to hold out
        assert all(r["validation"] is None and r["folds"] == {} for r in lags.values())
    ceiling = p.ceiling()
    assert set(ceiling) == set(p.te["clip"])
    for c, (alone, others, itself) in ceiling.items():
        assert itself < alone, (c, alone, itself)
    cov = p.coverage()
    for c, r in cov["training"].items():
        assert r["distance_mm"] >= 0 and r["neighbour_mm"] > 0 and 0 < r["share_pct"] <= 100
    assert cov["body_pixels"] > 0 and all(0 <= s < 1 for _, s in cov["shown"])
    assert isinstance(p.drop(), dict) and list(p.curve(draws=1))[-1] == len(p.clips)


@pytest.mark.slow
def test_still_body_runs_and_settle_shift_floor(tiny_dataset_dir):
    """``sim_still.still_runs``: the dataset's own settings repeat the stored clip's first frame, damping stills the
    cloth, bad settings are one error; ``sim_repeatability.settle_shift``: runs shifted in time give a floor."""
    from sim_repeatability import Clip, clips_of, settle_shift
    from sim_still import still_runs

    from skinfree.data.dataset import GarmentDataset
    from skinfree.errors import SkinfreeError

    runs = still_runs(str(tiny_dataset_dir), frames=6, sets=["air_damping=300", "air_damping=0,tri_ka=0"])
    assert [r["label"] for r in runs] == ["the dataset's settings", "air_damping=300", "air_damping=0,tri_ka=0"]
    own, damped = runs[0], runs[1]
    assert own["failed"] is None and own["start_mm"] < 0.5, own
    assert damped["step_mm"] < own["step_mm"], (own, damped)
    with pytest.raises(SkinfreeError, match="unknown config key 'no_such_field'"):
        still_runs(str(tiny_dataset_dir), frames=6, sets=["air_damping=1,no_such_field=1"])
    with pytest.raises(SkinfreeError, match="at least 6"):
        still_runs(str(tiny_dataset_dir), frames=5)

    ds = GarmentDataset(tiny_dataset_dir)
    cid = clips_of(ds, max_clips=1)[0]
    r = settle_shift(Clip(ds, cid), [1, 2])
    assert len(r["rmse_mm"]) == 2 and all(e > 0 for e in r["rmse_mm"])
    assert r["floor_scaled_mm"] == pytest.approx(r["floor_mm"] * math.sqrt(3 / 2))
    assert 0 < r["floor_mm"] <= max(r["rmse_mm"]) and len(r["per_frame_mm"]) == len(Clip(ds, cid).stored)
    with pytest.raises(SkinfreeError, match="no finished clip"):
        clips_of(ds, ["no_such_clip"])


@pytest.mark.slow
def test_energy_probe_sees_damping_take_energy_out():
    """``sim_energy.energy_run`` (a kicked hanging sheet, no contact): air damping lowers the energy ratio."""
    from sim_energy import check, energy_run

    runs = [energy_run(grid=6, seconds=1, substeps=4, air_damping=d) for d in (0.0, 30.0)]
    for r in runs:
        assert len(r["trace"]) == 30 and r["kick_mj"] > 0 and r["gain"] == r["trace"][-1]
        assert r["peak"] >= max(r["late_mean"], r["gain"]) and 0 < r["peak_s"] <= 1
    assert runs[1]["gain"] < runs[0]["gain"] - 0.3, (runs[0]["gain"], runs[1]["gain"])
    for bad in ({"kick": 0}, {"membrane_damping": -1}, {"membrane": 0}, {"grid": 2}):
        with pytest.raises(ValueError, match="need --grid"):
            check(**bad)


def test_the_speed_benchmarks_name_the_cpu_they_ran_on():
    from _flops import cpu_label

    label = cpu_label()
    isa = torch.backends.cpu.get_cpu_capability()
    assert re.fullmatch(rf".+ \({re.escape(isa)}, native bf16: (yes|no)\)", label), label
