"""The ground-truth generator: real simulated clips, resumable generation, clear errors."""

import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest
import torch
from scipy.spatial import cKDTree

from skinfree.data.dataset import GarmentDataset
from skinfree.data.generate import generate, simulate_clip
from skinfree.data.presets import GarmentSpec, Preset
from skinfree.errors import SimulationFailed, SkinfreeError
from skinfree.sim.cloth import SimConfig, simulate

REPO = Path(__file__).resolve().parent.parent
SKINFREE = [sys.executable, "-m", "skinfree.cli"]


def test_tiny_clips_are_plausible(tiny_dataset, body):
    ds = tiny_dataset
    assert len(ds.clip_ids()) == len(ds.planned_clips) == 2
    assert ds.clip_ids("train") and ds.clip_ids("test")
    tpl = ds.template("tshirt")
    for cid in ds.clip_ids():
        c = ds.load_clip(cid)
        v = c.garment_vertices
        assert v.shape == (16, tpl.num_vertices, 3) and v.dtype == np.float32
        assert np.isfinite(v).all()
        assert (c.quality["inside_fraction"] <= 0.01).all(), c.quality["inside_fraction"]
        assert (c.quality["max_depth_m"] <= 0.010).all(), c.quality["max_depth_m"]
        bv = ds.body_vertices(c).numpy()
        # stays on the body: every frame, the garment hugs the body (median gap under 4 cm)
        for t in range(0, 16, 5):
            gap = cKDTree(bv[t]).query(v[t])[0]
            assert np.median(gap) < 0.04
        # moves with the body: garment displacement follows body displacement near it
        near = cKDTree(bv[0]).query(v[0])[1]
        body_disp = np.linalg.norm(bv[-1, near] - bv[0, near], axis=1)
        garm_disp = np.linalg.norm(v[-1] - v[0], axis=1)
        assert garm_disp.max() > 0.02, "the garment must not be a frozen template"
        moving = body_disp > np.percentile(body_disp, 75)
        assert garm_disp[moving].mean() > 0.5 * body_disp[moving].mean()


@pytest.mark.slow
def test_simulation_failure_is_detected_and_never_written(tiny_dataset, tmp_path, body):
    tpl = tiny_dataset.template("tshirt")
    rest = body.rest_vertices().numpy()[None].repeat(3, 0)
    # an absurd stretch limit makes the normal settle count as an explosion
    with pytest.raises(SimulationFailed, match="exploded"):
        simulate(tpl, rest, body.faces.numpy(), 30.0, SimConfig(settle_frames=1, substeps=2, max_stretch=1.0001))
    # the speed limit is live too (the state's zero-copy view once aliased the previous frame: speed was 0)
    with pytest.raises(SimulationFailed, match=r"max speed \d"):
        simulate(tpl, rest, body.faces.numpy(), 30.0, SimConfig(settle_frames=1, substeps=2, max_speed=1e-9))
    # through the dataset: the clip is marked failed, no data file appears
    import shutil

    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset.root, root, ignore=shutil.ignore_patterns("clips", "render_cache"))
    m = json.loads((root / "manifest.json").read_text())
    m["sim"]["max_stretch"] = 1.0001
    (root / "manifest.json").write_text(json.dumps(m))
    (root / "clips").mkdir()
    cid = sorted(m["clips"])[0]
    r = simulate_clip(str(root), cid)
    assert r["status"] == "failed" and "exploded" in r["error"]
    assert not (root / "clips" / f"{cid}.npz").exists()
    assert json.loads((root / "clips" / f"{cid}.failed.json").read_text())["clip"] == cid


@pytest.mark.slow
def test_a_garments_own_sim_settings_reach_its_clips(tiny_dataset, tmp_path):
    import shutil

    from skinfree.data.generate import Plan, garment_spec_from_arg
    from skinfree.data.presets import get_preset

    root = tmp_path / "ds"
    shutil.copytree(tiny_dataset.root, root, ignore=shutil.ignore_patterns("clips", "render_cache"))
    m = json.loads((root / "manifest.json").read_text())
    m["sim_templates"] = {"tshirt": {"max_stretch": 1.0001}}
    (root / "manifest.json").write_text(json.dumps(m))
    (root / "clips").mkdir()
    ds = GarmentDataset(root)
    assert ds.sim_settings("tshirt")["max_stretch"] == 1.0001 and m["sim"]["max_stretch"] > 2
    r = simulate_clip(str(root), sorted(m["clips"])[0])
    assert r["status"] == "failed" and "exploded" in r["error"]
    from skinfree.data.info import format_dataset_summary

    text = format_dataset_summary({"root": str(root), "preset": "tiny", "templates": m["templates"], "clips": [],
                                   "body_shapes": m["body_shapes"], "sim_templates": m["sim_templates"]})
    assert "template tshirt:" in text and "max_stretch=1.0001" in text
    # `--garment skirt` keeps the preset's own settings for it, and they are part of the plan
    bench = get_preset("benchmark")
    assert garment_spec_from_arg("skirt", bench).sim == {"air_damping": 10.0}
    assert garment_spec_from_arg("dress", bench).sim == {"air_damping": 10.0}
    assert garment_spec_from_arg("tshirt", bench).sim == {}
    p = get_preset("tiny")
    before = Plan(p).digest()
    p.garments[0].sim = {"air_damping": 1.0}
    assert Plan(p).digest() != before
    p.garments[0].sim = {"air_drag": 1.0}
    with pytest.raises(SkinfreeError, match="simulation settings: unknown config key 'air_drag'"):
        generate(p, tmp_path / "bad", progress=False)


MICRO = (
    "from skinfree.data.generate import generate\n"
    "from skinfree.data.presets import GarmentSpec, Preset\n"
    "p = Preset('micro', [GarmentSpec('pants', 'pants', {'edge': 0.04})], {'s0': [0.5]*6},"
    " ['walk_00', 'squat_00', 'twist_00'], ['walk_03'], num_frames=5, settle_frames=2, substeps=4, drape_s=0.1)\n"
    "import sys; generate(p, sys.argv[1], progress=False)\n"
)


@pytest.mark.slow
def test_kill_and_resume_loses_nothing(tmp_path):
    out = tmp_path / "micro"
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    proc = subprocess.Popen([sys.executable, "-c", MICRO, str(out)], env=env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL, start_new_session=True)
    deadline = time.time() + 240

    def finished():  # pathlib's glob matches the dot-named temporaries too
        return [p for p in (out / "clips").glob("*.npz") if not p.name.startswith(".")]

    while time.time() < deadline and not finished():
        time.sleep(0.2)
    assert finished(), "no clip finished before the kill"
    os.killpg(proc.pid, signal.SIGKILL)
    proc.wait()
    first = {p.name: p.read_bytes() for p in finished()}
    assert 1 <= len(first) < 4
    subprocess.run([sys.executable, "-c", MICRO, str(out)], env=env, check=True, capture_output=True)
    ds = GarmentDataset(out)
    assert ds.clip_ids() == sorted(ds.planned_clips)  # all 4, none lost
    for cid in ds.clip_ids():
        assert ds.load_clip(cid).garment_vertices.shape[0] == 5  # none partial
    for name, data in first.items():  # finished clips were skipped, not redone
        assert (out / "clips" / name).read_bytes() == data
    assert not [p for p in out.rglob("*") if p.name.endswith(".tmp") or ".tmp." in p.name]


def _cli(*args, **kw):
    env = dict(os.environ, PYTHONPATH=str(REPO / "src"))
    return subprocess.run([*SKINFREE, *args], capture_output=True, text=True, env=env, **kw)


@pytest.mark.slow
def test_cli_user_errors_are_one_line_exit_2(tmp_path, tiny_dataset_dir):
    cases = [
        ("data", "generate", "--preset", "huge", "--out", str(tmp_path / "a")),
        ("data", "generate", "--preset", "tiny", "--out", str(tmp_path / "b"), "--garment", "poncho"),
        ("data", "generate", "--preset", "demo", "--out", str(tiny_dataset_dir)),  # a different dataset
        ("data", "generate", "--preset", "tiny", "--out", str(tmp_path / "c"), "--shard", "3/2"),
        ("data", "info", str(tmp_path / "nothing")),
    ]
    (tmp_path / "empty.obj").write_text("# no faces\n")
    cases.append(("data", "generate", "--preset", "tiny", "--out", str(tmp_path / "d"), "--garment",
                  str(tmp_path / "empty.obj")))
    for args in cases:
        r = _cli(*args)
        assert r.returncode == 2, (args, r.stdout, r.stderr)
        assert r.stderr.startswith("error: ") and r.stderr.count("\n") == 1, r.stderr
        assert "Traceback" not in r.stderr
    # the existing dataset was not touched by the refused run
    assert len(GarmentDataset(tiny_dataset_dir).clip_ids()) == 2


@pytest.mark.slow
def test_cli_help_everywhere():
    for args in (["--help"], ["data", "--help"], ["data", "generate", "--help"], ["data", "info", "--help"],
                 ["data", "preview", "--help"]):
        r = _cli(*args)
        assert r.returncode == 0 and "usage:" in r.stdout


@pytest.mark.slow
def test_info_and_preview(tiny_dataset_dir, tmp_path):
    r = _cli("data", "info", str(tiny_dataset_dir))
    assert r.returncode == 0 and "2 done" in r.stdout and "tshirt" in r.stdout
    r = _cli("data", "preview", str(tiny_dataset_dir), "--out", str(tmp_path), "--frame", "0", "--frame", "15")
    assert r.returncode == 0, r.stderr
    pngs = sorted(tmp_path.glob("*.png"))
    assert len(pngs) == 2
    from PIL import Image

    im = np.asarray(Image.open(pngs[0]).convert("RGB")).astype(float)
    assert im.std() > 10  # a drawing, not a blank page
    r = _cli("data", "preview", str(tiny_dataset_dir), "--out", str(tmp_path), "--frame", "99")
    assert r.returncode == 2 and "frame 99" in r.stderr


def test_failed_disk_write_keeps_old_file(tmp_path, monkeypatch):
    from skinfree.io import atomic_write_json

    p = tmp_path / "m.json"
    atomic_write_json(p, {"a": 1})

    def boom(*a, **k):
        raise OSError(28, "No space left on device")

    monkeypatch.setattr(os, "replace", boom)
    with pytest.raises(SkinfreeError, match="No space left"):
        atomic_write_json(p, {"a": 2})
    assert json.loads(p.read_text()) == {"a": 1}
    assert [q.name for q in tmp_path.iterdir()] == ["m.json"]


def test_shards_partition_the_clips(tmp_path):
    p = Preset("p", [GarmentSpec("tshirt", "tshirt")], {"s0": [0.5] * 6}, ["walk_00", "run_00", "twist_00"],
               ["walk_04"], num_frames=3)
    from skinfree.data.generate import Plan, parse_shard

    ids = sorted(Plan(p).clips())
    parts = [[c for k, c in enumerate(ids) if k % 3 == i] for i in range(3)]
    assert sorted(sum(parts, [])) == ids and all(parts)
    assert parse_shard("1/3") == (1, 3)
    with pytest.raises(SkinfreeError):
        parse_shard("a/b")


@pytest.mark.slow
def test_generate_accepts_mocap_windows_and_motion_files(tmp_path):
    """A built-in mocap window and a .bvh file given as motions simulate like procedural ones."""
    from skinfree.data.generate import generate, motion_record
    from skinfree.motion import builtin_mocap_path

    bvh = tmp_path / "hop.bvh"
    bvh.write_bytes(builtin_mocap_path("131_03_hop").read_bytes())
    p = Preset("m", [GarmentSpec("pants", "pants", {"edge": 0.05})], {"s0": [0.5] * 6}, ["131_01_walk@2-2.2"],
               [f"{bvh}@1-1.2"], num_frames=9, settle_frames=2, substeps=4, drape_s=0.1, ramp_s=0.1)
    s = generate(p, tmp_path / "ds", progress=False)
    assert not s["failed"] and len(s["done"]) == 2
    ds = GarmentDataset(tmp_path / "ds")
    assert sorted(ds.planned_clips) == ["pants__s0__131_01_walk@2-2.2", "pants__s0__hop@1-1.2"]
    assert ds.planned_clips["pants__s0__hop@1-1.2"]["kind"] == "file"
    c = ds.load_clip("pants__s0__hop@1-1.2")
    assert c.garment_vertices.shape[0] == 9 and np.abs(c.motion.poses[0]).max() == 0  # ramps in from rest
    assert np.abs(c.motion.poses[-1]).max() > 0.05
    # the file's content, not its path, is part of the dataset's identity
    assert motion_record(f"{bvh}@1-1.2")["source"] == str(bvh.resolve())
    with pytest.raises(SkinfreeError, match="window"):
        motion_record("walk_03@1-2")
    with pytest.raises(SkinfreeError):
        motion_record("131_01_walk@3-1")


@pytest.mark.slow
def test_a_walking_body_carries_its_garment(body):
    """A body gliding forward at 1.2 m/s keeps its shirt: the simulation frame travels with the root."""
    from skinfree.garments.builtin import make_builtin

    tpl = make_builtin("tshirt", body, edge=0.05)
    rest = body.rest_vertices().numpy()
    n = 12
    shift = np.zeros((n, 3), np.float32)
    shift[4:, 1] = -1.2 / 30.0 * np.arange(1, n - 3)  # starts abruptly at frame 4
    bv = rest[None] + shift[:, None]
    cfg = SimConfig(settle_frames=2, substeps=5)
    res = simulate(tpl, bv, body.faces.numpy(), 30.0, cfg, root_translation=shift)
    moved = (res.vertices[-1] - res.vertices[3]).mean(0)
    assert moved[1] == pytest.approx(shift[-1, 1], abs=0.02), "the garment goes where the body goes"
    assert res.quality["inside_fraction"].max() < 0.01
    # the same physics as in the world frame (the frame's acceleration acts as a force): measured 9 mm at the
    # abrupt start, 3-4 mm after
    world = simulate(tpl, bv, body.faces.numpy(), 30.0, SimConfig(settle_frames=2, substeps=5, carry_horizontal=False))
    rms = np.sqrt((np.linalg.norm(world.vertices - res.vertices, axis=-1) ** 2).mean(1))
    assert rms.max() < 0.015


@pytest.mark.slow  # two simulations
def test_air_damping_slows_the_cloth_and_bad_values_are_refused(tiny_dataset, body):
    """``SimConfig.air_damping``: the cloth's velocity decays at that rate, so a shirt dropped from its template
    onto a motionless body moves less in the same frames; a negative rate is refused."""
    tpl = tiny_dataset.template("tshirt")
    rest = body.rest_vertices().numpy()[None].repeat(4, 0)
    steps = {}
    for air in (0.0, 30.0):
        res = simulate(tpl, rest, body.faces.numpy(), 30.0, SimConfig(settle_frames=0, substeps=2, air_damping=air))
        steps[air] = float(np.linalg.norm(res.vertices[-1] - tpl.vertices, axis=1).mean())
    assert steps[0.0] > 0 and steps[30.0] < 0.8 * steps[0.0]
    with pytest.raises(SimulationFailed, match="air_damping"):
        simulate(tpl, rest, body.faces.numpy(), 30.0, SimConfig(settle_frames=0, substeps=2, air_damping=-1))
