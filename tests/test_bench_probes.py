"""The closed-form probes of benchmarks/bench_generalisation.py: the mirror's pixel maps, and a run on tiny data."""

import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import torch

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "benchmarks"))

from bench_generalisation import mirror_images, mirror_sources  # noqa: E402


def test_mirror_flips_each_view_negates_x_and_is_its_own_inverse():
    g = torch.Generator().manual_seed(0)
    valid = torch.zeros(2, 6, 8, dtype=torch.bool)
    valid[:, 1:5, 1:7] = True
    valid[0, 2, 7] = True  # its mirror (column 0) is not covered: it takes the nearest pixel whose mirror is
    img = torch.randn(3, 2, 3, 6, 8, generator=g, dtype=torch.float64)
    src = mirror_sources(valid)
    out = mirror_images(img, src, valid)
    assert torch.equal(out[:, 1, 0, 2, 1], -img[:, 1, 0, 2, 6])  # x negated
    assert torch.equal(out[:, 1, 1:, 2, 1], img[:, 1, 1:, 2, 6])
    assert torch.equal(out[:, 0, 1:, 2, 7], img[:, 0, 1:, 2, 1])  # (2, 7) is nearest to (2, 6), whose mirror is (2, 1)
    assert float((out * ~valid[:, None]).abs().sum()) == 0  # nothing outside the cover
    both = (valid & valid.flip(-1))[:, None].expand(-1, 3, -1, -1)
    twice = mirror_images(out, src, valid)
    assert torch.equal(twice[:, both], img[:, both])
    sym = torch.zeros(2, 3, 6, 8, dtype=torch.float64)
    sym[:, 0] = torch.linspace(-1, 1, 8)  # x grows to the right, symmetric about the middle
    sym[:, 1:] = torch.rand(2, 2, 6, 1, generator=g, dtype=torch.float64)  # the same along each row
    sym = sym * valid[:, None]
    torch.testing.assert_close(mirror_images(sym, src, valid)[both], sym[both])


def test_generalisation_mirror_and_velocity_probes_run_on_tiny_data(tiny_dataset_dir):
    cmd = [sys.executable, str(REPO / "benchmarks" / "bench_generalisation.py"), "--data", str(tiny_dataset_dir),
           "--garment", "tshirt", "--probes", "mirror", "velocity", "parts", "blend", "--threads", "1"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    out = p.stdout
    assert "with their mirrors too" in out and "in the linear part, weight 3" in out and "damping 1:" in out
    assert "blended:" in out and "-> its own" in out and "blend: the garment's bones" in out
    figures = [float(v) for v in re.findall(r"all (\d+\.\d+)\)", out)]
    assert len(figures) >= 6 and all(0 < v < 1000 for v in figures)


def test_lags_and_anchors_probes_run_on_tiny_data(tiny_dataset_dir):
    cmd = [sys.executable, str(REPO / "benchmarks" / "bench_generalisation.py"), "--data", str(tiny_dataset_dir),
           "--garment", "tshirt", "--probes", "lags", "anchors", "sides", "--validate", "--threads", "1"]
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    out = p.stdout
    assert "  none:" in out and "[2, 4, 8, 16]:" in out and "all three channels" in out and "the anchor alone" in out
    assert "validation needs two groups" in out  # the tiny data has one training clip
    assert "weight 0 (the default):" in out and "  weight 2:" in out
    figures = [float(v) for v in re.findall(r"all (\d+\.\d+)\)", out)]
    assert len(figures) >= 1 + 5 + 6 + 4 and all(0 < v < 1000 for v in figures)


def test_clip_groups_keep_a_kind_together_and_split_the_gait_seeds():
    from bench_generalisation import clip_group

    ids = ["skirt__s0__walk_00", "skirt__s0__walk_01", "skirt__s0__gait_00", "skirt__s0__gait_03",
           "skirt__s0__gait_04", "skirt__s0__01_01_jumps@4-5.967", "skirt__s0__dance_07_a135",
           "skirt__s0__humanoid3d_walk@0-1.967"]
    assert [clip_group(c) for c in ids] == ["walk", "walk", "gait0", "gait0", "gait1", "cmu", "dance", "deepmimic"]


def test_variant_clips_keep_their_source_group_and_name_their_variant():
    from bench_generalisation import clip_group, variant_of

    ids = ["skirt__s0__humanoid3d_walk@0-1.967", "skirt__s0__humanoid3d_walk~mirror@0-1.967",
           "skirt__s0__humanoid3d_run~mirror~speed0.8@0-1.967", "skirt__s0__131_01_walk~speed0.8@4-6",
           "skirt__s0__gait_03"]
    assert [clip_group(c) for c in ids] == ["deepmimic", "deepmimic", "deepmimic", "cmu", "gait0"]
    assert [variant_of(c) for c in ids] == ["", "~mirror", "~mirror~speed0.8", "~speed0.8", ""]


def test_shrunk_anchor_with_one_feature_is_the_bases_half_gain_and_recovers_a_clean_map():
    from bench_generalisation import shrunk_anchor

    g = torch.Generator().manual_seed(0)
    f = torch.randn(200, 5, 1, generator=g, dtype=torch.float64)
    gain = torch.tensor([0.2, 0.5, 1.0, 1.7, -0.3], dtype=torch.float64)
    y = f[..., 0] * gain + 0.3 + 0.01 * torch.randn(200, 5, generator=g, dtype=torch.float64)
    beta, const = shrunk_anchor(f, y, 0)
    fc, yc = f[..., 0] - f[..., 0].mean(0), y - y.mean(0)
    ls = (fc * yc).mean(0) / (fc * fc).mean(0)
    torch.testing.assert_close(beta[:, 0], 1 + 0.5 * (ls - 1))  # the base's anchor gain at 0.5
    torch.testing.assert_close(const, y.mean(0) - beta[:, 0] * f[..., 0].mean(0))
    # two features, the second carrying the signal: the shrunk fit moves most of the way towards it
    f2 = torch.cat([f, torch.randn(200, 5, 1, generator=g, dtype=torch.float64)], 2)
    y2 = 2.0 * f2[..., 1]
    beta2, _ = shrunk_anchor(f2, y2, 0)
    assert bool((beta2[:, 1] > 0.8).all()) and bool((beta2[:, 0].abs() < 0.7).all())


def test_part_labels_merge_small_groups_into_their_neighbours():
    from bench_generalisation import part_labels

    x = np.linspace(0, 1, 20)
    verts = np.stack([x, np.zeros(20), np.zeros(20)], 1)
    w = np.zeros((20, 4))
    w[:9, 1] = 1  # 9 vertices on bone 1, 10 on bone 3, one stray on bone 2 inside bone 3's run
    w[9:, 3] = 1
    w[15] = [0, 0, 1, 0]
    lab = part_labels(w, verts, 0.2)
    assert lab.tolist() == [0] * 9 + [1] * 11  # the stray joins its neighbours; labels run 0..P-1
    assert part_labels(w, verts, 0.6).tolist() == [0] * 20  # the smaller of the two joins the larger


def test_still_body_and_settle_shift_benches_run_on_tiny_data(tiny_dataset_dir):
    """``bench_sim_still.py`` (the cloth on a motionless body, one run per ``--set``) and
    ``bench_sim_repeatability.py --settle-shift`` run, print their figures and refuse bad settings in one line."""
    still = [sys.executable, str(REPO / "benchmarks" / "bench_sim_still.py"), "--data", str(tiny_dataset_dir),
             "--frames", "6", "--threads", "1"]
    p = subprocess.run(still + ["--set", "air_damping=30", "--set", "air_damping=0,tri_ka=0"], capture_output=True,
                       text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    runs = re.findall(r"^(.*): \d+ s; motion on the still body: (\d+\.\d+) mm RMS", p.stdout, re.M)
    assert [r[0] for r in runs] == ["the dataset's settings", "air_damping=30", "air_damping=0,tri_ka=0"]
    assert "0.00 mm from the stored clip's" in p.stdout or "frame 0" in p.stdout
    bad = subprocess.run(still + ["--set", "air_damping=1,no_such_field=1"], capture_output=True, text=True,
                         timeout=600)
    assert bad.returncode == 2 and "unknown config key 'no_such_field'" in bad.stderr and "Traceback" not in bad.stderr
    shift = [sys.executable, str(REPO / "benchmarks" / "bench_sim_repeatability.py"), "--data",
             str(tiny_dataset_dir), "--max-clips", "1", "--settle-shift", "1", "2"]
    p = subprocess.run(shift, capture_output=True, text=True, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    assert len(re.findall(r"more settling frames: RMSE to the stored clip mm \d+\.\d+", p.stdout)) == 2
    assert "the 3 runs' RMS distance from their mean" in p.stdout
    bad = subprocess.run(shift[:-2] + ["0"], capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "--settle-shift" in bad.stderr


def test_energy_bench_sees_damping_take_energy_out():
    """``bench_sim_energy.py`` (a kicked hanging sheet, no contact) prints the energy ratio; air damping lowers it."""
    energy = [sys.executable, str(REPO / "benchmarks" / "bench_sim_energy.py"), "--grid", "6", "--seconds", "1",
              "--substeps", "4"]
    gains = []
    for damping in ("0", "30"):
        p = subprocess.run(energy + ["--air-damping", damping], capture_output=True, text=True, timeout=600)
        assert p.returncode == 0, p.stderr[-2000:]
        assert len(re.findall(r"^  t \d\.\d s: kinetic \d+\.\d+ mJ", p.stdout, re.M)) == 3
        gains.append(float(re.search(r"^energy gain: (-?\d+\.\d+)$", p.stdout, re.M).group(1)))
        peak, late = re.search(r"^peak: (-?\d+\.\d+) at t \d\.\d\d s; mean over the second half: (-?\d+\.\d+)$",
                               p.stdout, re.M).groups()
        assert float(peak) >= max(float(late), gains[-1]), p.stdout
    assert gains[1] < gains[0] - 0.3, gains
    bad = subprocess.run(energy + ["--kick", "0"], capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "--kick > 0" in bad.stderr and "Traceback" not in bad.stderr
    bad = subprocess.run(energy + ["--membrane-damping", "-1"], capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "--membrane-damping >= 0" in bad.stderr and "Traceback" not in bad.stderr
    bad = subprocess.run(energy + ["--membrane", "0"], capture_output=True, text=True, timeout=600)
    assert bad.returncode == 2 and "--membrane > 0" in bad.stderr and "Traceback" not in bad.stderr


def test_the_speed_benchmarks_name_the_cpu_they_ran_on():
    from _flops import cpu_label

    label = cpu_label()
    isa = torch.backends.cpu.get_cpu_capability()
    assert re.fullmatch(rf".+ \({re.escape(isa)}, native bf16: (yes|no)\)", label), label
