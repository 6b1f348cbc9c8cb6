"""`skinfree data import cloth3d`: synthetic CLOTH3D-format sequence folders (info.mat, .obj, .pc16; a z-up
scene) on a synthetic SMPL model import into the same dataset format and train; bad folders fail in one line."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from smpl_testutil import tube_garment, write_cloth3d_folder, write_smpl_npz

from skinfree.cli import main
from skinfree.data.dataset import GarmentDataset

torch.set_num_threads(1)


@pytest.fixture(scope="module")
def cloth3d(tmp_path_factory):
    from skinfree.body import get_body

    root = tmp_path_factory.mktemp("c3d")
    write_smpl_npz(root / "models")
    spec = f"smpl:{root / 'models'}"
    body = get_body(spec)
    write_cloth3d_folder(root / "train", body)
    return root / "train", spec, body


@pytest.mark.slow
def test_cloth3d_imports_and_trains(tmp_path, cloth3d, capsys):
    src, spec, body = cloth3d
    out = tmp_path / "ds"
    assert main(["data", "import", "cloth3d", str(src), "--body", spec, "--out", str(out), "--quiet"]) == 0
    ds = GarmentDataset(out)
    m = ds.manifest
    assert m["import"]["up"] == "z" and m["body"] == body.name
    assert ds.template_names == ["01_01_s0_tshirt", "02_04_s1_tshirt", "05_20_s2_tshirt"]
    assert m["split"]["test"] == ["05_20_s2_tshirt__05_20_s2__05_20_s2"]
    # the rest mesh (root-relative, z-up) lands on the zero-pose body: the true rest garment
    rest, faces = tube_garment()
    t = ds.template("02_04_s1_tshirt")
    assert np.abs(t.vertices - rest).max() < 1e-3 and np.array_equal(t.faces, faces)
    assert t.body_shape[1] == pytest.approx(0.5)
    # the z-up scene arrives upright in the world, the garment on the body (float16 caches: ~mm)
    c = ds.load_clip("02_04_s1_tshirt__02_04_s1__02_04_s1")
    bv = ds.body_vertices(c).numpy()
    assert c.garment_vertices.shape == (8, 160, 3)
    assert bv[:, :, 2].max(1).min() - bv[:, :, 2].min(1).max() > 1.5  # tall along z
    assert np.abs(c.garment_vertices.mean(1)[:, :2] - bv.mean(1)[:, :2]).max() < 0.05
    assert c.quality["max_stretch"].max() < 1.6
    run = tmp_path / "run"
    sets = ["render.image_size=16", "model.encoder.patch_size=4", "model.encoder.depth=1", "model.encoder.embed_dim=32",
            "model.encoder.num_heads=2", "model.refine.num_blocks=1", "model.refine.num_heads=2",
            "model.decoder.channels=16", "model.decoder.min_channels=8", "model.decoder.groups=4",
            "model.decoder.res_blocks=1", "batch_size=2", "iterations=1", "data.val_split=null",
            "data.train_max_frames=6", "ckpt_every=1", "val_every=1", "optim.warmup_steps=1"]
    assert main(["train", "--data", str(out), "--out", str(run), "--modality", "pos",
                 *[x for s in sets for x in ("--set", s)]]) == 0
    capsys.readouterr()


def test_cloth3d_bad_folders(tmp_path, cloth3d, capsys):
    import shutil

    src, spec, _ = cloth3d

    def run(name, damage):
        folder = tmp_path / name
        shutil.copytree(src / "01_01_s0", folder / "01_01_s0")
        damage(folder / "01_01_s0")
        out = tmp_path / f"out_{name}"
        rc = main(["data", "import", "cloth3d", str(folder), "--body", spec, "--out", str(out), "--quiet"])
        err = capsys.readouterr().err
        assert rc == 2 and not out.exists() and err.count("\n") == 1, (name, err)
        return err

    pc = lambda f: f / "Tshirt.pc16"  # noqa: E731
    assert "is missing" in run("missing", lambda f: pc(f).unlink())
    assert "not a PC2 point cache" in run("garbage", lambda f: pc(f).write_bytes(b"x" * 40))
    assert "too short" in run("short", lambda f: pc(f).write_bytes(pc(f).read_bytes()[:-6]))
    assert "not a readable .mat" in run("mat", lambda f: (f / "info.mat").write_bytes(b"nope"))

    def fewer_frames(f):
        b = pc(f).read_bytes()
        import struct

        n = struct.unpack("<i", b[16:20])[0]
        pc(f).write_bytes(b[:28] + struct.pack("<i", 7) + b[32 : 32 + 7 * n * 6])
    assert "frame counts differ: poses 8, Tshirt.pc16 7" in run("frames", fewer_frames)
    # a female body model leaves male sequences out
    male = tmp_path / "male"
    from skinfree.body import get_body

    write_smpl_npz(tmp_path / "fm", "SMPL_FEMALE.npz")
    write_cloth3d_folder(male, get_body(spec), samples=("09_01_s0",), frames=4, gender=1)
    rc = main(["data", "import", "cloth3d", str(male), "--body", f"smpl:{tmp_path / 'fm'}", "--out",
               str(tmp_path / "o2"), "--quiet"])
    assert rc == 2 and "no cloth3d sequences" in capsys.readouterr().err
