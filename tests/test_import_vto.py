"""`skinfree data import vto`: a synthetic VTO-format folder on a synthetic SMPL model imports, trains at tiny
scale and evaluates; resuming; malicious and malformed pickles are refused with one line, nothing written."""

from __future__ import annotations

import json
import os
import pickle

import numpy as np
import pytest
import torch
from smpl_testutil import tube_garment, write_smpl_npz, write_vto_folder

from skinfree.cli import main
from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError

torch.set_num_threads(1)

TINY = ["render.image_size=16", "model.encoder.patch_size=4", "model.encoder.depth=2", "model.encoder.embed_dim=32",
        "model.encoder.num_heads=2", "model.refine.num_blocks=1", "model.refine.num_heads=2",
        "model.decoder.channels=16", "model.decoder.min_channels=8", "model.decoder.groups=4",
        "model.decoder.res_blocks=1", "batch_size=2", "optim.warmup_steps=1", "log_every=1", "iterations=2",
        "ckpt_every=2", "val_every=2", "data.val_split=null", "data.train_max_frames=4"]


@pytest.fixture(scope="module")
def vto(tmp_path_factory):
    """(VTO folder, body name, body) with three sequences: two subjects, two motions."""
    from skinfree.body import get_body

    root = tmp_path_factory.mktemp("vto")
    write_smpl_npz(root / "models")
    spec = f"smpl:{root / 'models'}"
    body = get_body(spec)
    write_vto_folder(root / "tshirt" / "simulations", body)
    return root / "tshirt", spec, body


def _import(src, spec, out, *extra):
    return main(["data", "import", "vto", str(src), "--body", spec, "--out", str(out), "--quiet", *extra])


@pytest.mark.slow
def test_import_train_evaluate(tmp_path, vto, capsys):
    src, spec, body = vto
    out = tmp_path / "ds"
    assert _import(src, spec, out) == 0
    ds = GarmentDataset(out)
    m = ds.manifest
    assert m["body"] == body.name and m["import"]["up"] == "y"
    assert m["body_shapes"]["shape01"][0] == 1.0 and set(m["body_shapes"]) == {"shape00", "shape01"}
    assert m["split"] == {"train": ["tshirt__shape00__01_01", "tshirt__shape01__01_01"],
                          "test": ["tshirt__shape00__02_04"]}  # a held-out motion
    assert m["templates"]["tshirt"]["garment_type"] == "tshirt" and m["templates"]["tshirt"]["num_vertices"] == 160
    # the template is the garment at the zero pose (the synthetic data skinned it from there, +-1 cm waves)
    rest, faces = tube_garment()
    tpl = ds.template("tshirt")
    assert np.abs(tpl.vertices - rest).max() < 0.015 and np.array_equal(tpl.faces, faces)
    assert np.array_equal(tpl.body_shape, np.zeros(10))
    c = ds.load_clip("tshirt__shape01__01_01")
    assert c.garment_vertices.shape == (10, 160, 3) and c.motion.poses.shape == (10, 24, 3)
    assert c.motion.fps == pytest.approx(30.0) and c.motion.bone_names == body.bone_names
    assert set(c.quality) == {"inside_fraction", "max_depth_m", "max_stretch"}
    # world frame: z-up, the garment sits on the body (around the torso) in every frame
    bv = ds.body_vertices(c).numpy()
    assert bv[0, :, 2].max() - bv[0, :, 2].min() > 1.5
    centre = bv.mean(1)
    assert (np.linalg.norm(c.garment_vertices.mean(1)[:, :2] - centre[:, :2], axis=1) < 0.05).all()

    # train and evaluate unchanged, at tiny scale; and the LBS baseline
    run, lbs, rep = tmp_path / "run", tmp_path / "lbs", tmp_path / "report"
    sets = [x for s in TINY for x in ("--set", s)]
    assert main(["train", "--data", str(out), "--out", str(run), *sets]) == 0
    assert main(["baseline", "lbs", "--data", str(out), "--out", str(lbs), "--set", "steps=5", "--quiet"]) == 0
    assert main(["evaluate", "--runs", f"ours={run}", f"lbs={lbs}", "--data", str(out), "--out", str(rep),
                 "--quiet"]) == 0
    res = json.loads((rep / "metrics.json").read_text())
    row = res["clips"]["tshirt__shape00__02_04"]
    for lab in ("ours", "lbs"):
        assert np.isfinite(row[lab]["rmse_mm"]) and row[lab]["rmse_mm"] > 0, lab
    assert list((rep / "images").glob("*.png"))  # pictures drawn with the SMPL body
    capsys.readouterr()
    # predict a clip of the dataset; a procedural (anny) motion is refused in one line
    pred = tmp_path / "pred"
    assert main(["predict", "--run", str(run), "--motion", "tshirt__shape00__02_04", "--out", str(pred),
                 "--fusion", "fast", "--no-obj", "--quiet"]) == 0
    assert "RMSE vs simulation" in capsys.readouterr().out
    assert main(["predict", "--run", str(run), "--motion", "walk_01", "--out", str(pred), "--quiet"]) == 2
    assert "is a motion for anny" in capsys.readouterr().err


def test_import_resumes_and_refuses_another_dataset(tmp_path, vto, monkeypatch, capsys):
    import skinfree.data.importers.common as common

    src, spec, _ = vto
    out = tmp_path / "ds"
    real = common.clip_quality
    calls = []

    def dies_on_second(*a, **k):
        calls.append(1)
        if len(calls) == 2:
            raise KeyboardInterrupt
        return real(*a, **k)

    monkeypatch.setattr(common, "clip_quality", dies_on_second)
    assert _import(src, spec, out) == 130  # interrupted: one clip written, nothing partial
    assert len(list((out / "clips").glob("*.npz"))) == 1 and not list(out.rglob("*.tmp*"))
    monkeypatch.setattr(common, "clip_quality", real)
    first = next((out / "clips").glob("*.npz"))
    stamp = first.stat().st_mtime_ns
    assert _import(src, spec, out) == 0
    assert len(list((out / "clips").glob("*.npz"))) == 3 and first.stat().st_mtime_ns == stamp
    # a template lost after the manifest was written is rebuilt the same
    tpl = (out / "templates" / "tshirt.npz").read_bytes()
    (out / "templates" / "tshirt.npz").unlink()
    assert _import(src, spec, out) == 0
    assert np.array_equal(np.load(out / "templates" / "tshirt.npz")["vertices"],
                          np.load(__import__("io").BytesIO(tpl))["vertices"])
    capsys.readouterr()
    # other options make another dataset: refused
    assert _import(src, spec, out, "--stride", "2") == 2
    assert "holds a different dataset" in capsys.readouterr().err
    # options reach the clips
    out2 = tmp_path / "ds2"
    assert _import(src, spec, out2, "--stride", "2", "--max-frames", "4", "--test", "01_01") == 0
    ds = GarmentDataset(out2)
    assert ds.manifest["split"]["test"] == ["tshirt__shape00__01_01", "tshirt__shape01__01_01"]
    c = ds.load_clip("tshirt__shape00__02_04")
    assert c.num_frames == 4 and c.motion.fps == pytest.approx(15.0)


class _Evil:
    def __init__(self, path):
        self.path = path

    def __reduce__(self):
        return (os.system, (f"touch {self.path}",))


def _bad_input_case(tmp_path, vto, name: str, payload) -> str:
    src, spec, _ = vto
    folder = tmp_path / name
    folder.mkdir()
    good = sorted(src.rglob("*.pkl"))[0]
    (folder / good.name).write_bytes(good.read_bytes())
    (folder / f"tshirt_shape09_{name}.pkl").write_bytes(payload)
    out = tmp_path / f"out_{name}"
    rc = main(["data", "import", "vto", str(folder), "--body", spec, "--out", str(out), "--quiet"])
    assert rc == 2 and not out.exists(), name  # nothing written, not even the folder
    return name


def test_malicious_pickle_is_refused_and_never_runs(tmp_path, vto, capsys):
    sentinel = tmp_path / "pwned"
    _bad_input_case(tmp_path, vto, "evil", pickle.dumps({"poses": _Evil(sentinel)}, protocol=2))
    err = capsys.readouterr().err
    assert not sentinel.exists()
    assert err.count("\n") == 1 and "refused to load posix.system" in err and "Traceback" not in err
    # directly too, and with every protocol
    from skinfree.safe_pickle import load_pickle

    for proto in range(0, pickle.HIGHEST_PROTOCOL + 1):
        p = tmp_path / f"e{proto}.pkl"
        p.write_bytes(pickle.dumps([_Evil(sentinel)], protocol=proto))
        with pytest.raises(SkinfreeError, match="refused to load posix.system"):
            load_pickle(p)
    assert not sentinel.exists()


def test_malformed_sequences_are_one_line_errors(tmp_path, vto, capsys):
    src, _, _ = vto
    d = pickle.loads(sorted(src.rglob("*.pkl"))[0].read_bytes())
    cases = {
        "other objects": (pickle.dumps({**d, "conf": __import__("collections").OrderedDict(a=1)}),
                          "refused to load collections.OrderedDict"),
        "not a dict": (pickle.dumps([1, 2]), "holds a list, not a dict"),
        "frames": (pickle.dumps({**d, "vertices": d["vertices"][:-1]}), "frame counts differ: poses 10, vertices 9"),
        "missing key": (pickle.dumps({k: v for k, v in d.items() if k != "vertices"}), "has no 'vertices'"),
        "pose width": (pickle.dumps({**d, "poses": d["poses"][:, :70]}), "poses must be (T, 75)"),
        "truncated": (pickle.dumps(d)[:200], "not a readable pickle"),
        "faces": (pickle.dumps({**d, "faces": d["faces"] + 1000}), "face indices out of range"),
    }
    for name, (payload, msg) in cases.items():
        _bad_input_case(tmp_path, vto, name.replace(" ", "-"), payload)
        err = capsys.readouterr().err
        assert err.startswith("error: ") and msg in err and err.count("\n") == 1, (name, err)


def test_needs_an_smpl_body(tmp_path, vto, capsys):
    src, _, _ = vto
    assert main(["data", "import", "vto", str(src), "--body", "anny", "--out", str(tmp_path / "o")]) == 2
    assert "pass --body smpl:" in capsys.readouterr().err
    assert main(["data", "import", "vto", str(tmp_path / "nothing"), "--body", vto[1],
                 "--out", str(tmp_path / "o")]) == 2
    assert "is not a folder" in capsys.readouterr().err
