"""Synthetic SMPL-family model files (the real ones are licensed): the structure smplx reads, a small mesh.

The body is a closed capsule 1.7 m tall in SMPL's model frame (y-up, facing +z, feet at y = -1.15), with
joints at SMPL-like places, Gaussian skinning weights, betas that change height (beta0) and girth (beta1)
and small pose blend shapes, so that posing, shaping and skinning all do something measurable.
"""

from __future__ import annotations

import pickle
import sys
import types
from pathlib import Path

import numpy as np

SMPL_PARENTS = [-1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19, 20, 21]
# rough SMPL rest joints (model frame, metres); the arms stay inside the capsule's hull on purpose
_SMPL_JOINTS = np.array([
    [0.0, -0.25, 0.0], [0.08, -0.33, 0.0], [-0.08, -0.33, 0.0], [0.0, -0.13, 0.0], [0.09, -0.72, 0.0],
    [-0.09, -0.72, 0.0], [0.0, 0.0, 0.0], [0.09, -1.08, 0.0], [-0.09, -1.08, 0.0], [0.0, 0.06, 0.0],
    [0.09, -1.12, 0.05], [-0.09, -1.12, 0.05], [0.0, 0.25, 0.0], [0.06, 0.17, 0.0], [-0.06, 0.17, 0.0],
    [0.0, 0.38, 0.0], [0.14, 0.18, 0.0], [-0.14, 0.18, 0.0], [0.15, -0.05, 0.0], [-0.15, -0.05, 0.0],
    [0.15, -0.25, 0.0], [-0.15, -0.25, 0.0], [0.15, -0.3, 0.0], [-0.15, -0.3, 0.0],
])


def family_parents(num_joints: int) -> list[int]:
    """The joint tree of SMPL (24), SMPL+H (52: 3 joints per finger on the wrists) or SMPL-X (55: also jaw
    and eyes on the head, before the fingers)."""
    if num_joints == 24:
        return list(SMPL_PARENTS)
    par = SMPL_PARENTS[:22] + ([15, 15, 15] if num_joints == 55 else [])
    for wrist in (20, 21):
        for _ in range(5):
            first = len(par)
            par += [wrist, first, first + 1]
    return par


def capsule_body(n_around: int = 16, n_rings: int = 28) -> tuple[np.ndarray, np.ndarray]:
    """(V, 3) float64 vertices, (F, 3) faces of the closed body mesh: a surface of revolution 1.7 m tall about
    SMPL's up axis (y), feet at y = -1.15, an elliptic section (0.18 m wide, 0.126 m deep), outward winding."""
    y = np.linspace(-1.15, 0.55, n_rings + 2)
    u = (y - y[0]) / (y[-1] - y[0])
    r = 0.18 * np.sqrt(np.clip(1 - (2 * u - 1) ** 8, 0, 1))  # flat-ended capsule profile
    ang = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    rings = [np.stack([r[i] * np.cos(ang), np.full(n_around, y[i]), 0.7 * r[i] * np.sin(ang)], 1)
             for i in range(1, n_rings + 1)]
    v = np.concatenate([[[0.0, y[0], 0.0]], *rings, [[0.0, y[-1], 0.0]]])
    top = len(v) - 1
    f = []
    for a in range(n_around):
        b = (a + 1) % n_around
        f.append([0, 1 + a, 1 + b])  # bottom cap
        for i in range(n_rings - 1):
            p0, p1 = 1 + i * n_around, 1 + (i + 1) * n_around
            f += [[p0 + a, p1 + a, p1 + b], [p0 + a, p1 + b, p0 + b]]
        last = 1 + (n_rings - 1) * n_around
        f.append([last + a, top, last + b])  # top cap
    f = np.array(f)
    # orient outward: the signed volume must be positive
    tri = v[f]
    if np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() < 0:
        f = f[:, [0, 2, 1]]
    return v, f


def make_model_arrays(num_joints: int = 24, num_betas: int = 10, seed: int = 0) -> dict[str, np.ndarray]:
    """The arrays of a synthetic SMPL (24 joints), SMPL+H (52) or SMPL-X (55) model file."""
    rng = np.random.default_rng(seed)
    v, f = capsule_body()
    nv = len(v)
    parents = family_parents(num_joints)
    joints = np.zeros((num_joints, 3))
    joints[: min(24, num_joints)] = _SMPL_JOINTS[: min(24, num_joints)]
    for j in range(24, num_joints):  # extra joints a little below their parent
        joints[j] = joints[parents[j]] + [0.0, -0.02, 0.01]
    # J = J_regressor @ v reproduces the joints exactly: minimum-norm affine weights
    a = np.vstack([v.T, np.ones(nv)])
    jreg = (np.linalg.pinv(a) @ np.vstack([joints.T, np.ones(num_joints)])).T
    # the capsule has no arms: its vertices follow the trunk, legs and head joints only
    trunk = [j for j in range(min(24, num_joints)) if j not in (13, 14, 16, 17, 18, 19, 20, 21, 22, 23)]
    d = np.linalg.norm(v[:, None] - joints[None, trunk], axis=-1)
    w = np.zeros((nv, num_joints))
    w[:, trunk] = np.exp(-(d / 0.1) ** 2) + 1e-6
    w /= w.sum(1, keepdims=True)
    sd = np.zeros((nv, 3, num_betas))
    sd[:, 1, 0] = 0.05 * (v[:, 1] + 1.15) / 1.7  # beta0: +5 cm of height per unit
    sd[:, 0, 1] = 0.03 * v[:, 0] / 0.18  # beta1: girth
    sd[:, 2, 1] = 0.03 * v[:, 2] / 0.18
    sd[:, :, 2:] = rng.normal(0, 2e-4, (nv, 3, num_betas - 2))
    pd = rng.normal(0, 1e-4, (nv, 3, 9 * (num_joints - 1)))
    kt = np.vstack([np.array(parents, np.int64), np.arange(num_joints)])
    kt[0, 0] = 4294967295  # as in the real files (uint32 -1)
    return {
        "v_template": v, "f": f.astype(np.uint32), "shapedirs": sd, "posedirs": pd, "J_regressor": jreg,
        "kintree_table": kt.astype(np.int64), "weights": w,
    }


def write_smpl_npz(folder: Path, name: str = "SMPL_NEUTRAL.npz", **kw) -> Path:
    """Write a synthetic model as ``folder/name`` (an .npz of plain arrays) and return its path."""
    folder.mkdir(parents=True, exist_ok=True)
    arrays = make_model_arrays(**kw)
    if name.upper().startswith(("SMPLX", "SMPLH")):
        arrays.update(smplx_extras(len(arrays["v_template"])))
    np.savez(folder / name, **arrays)
    return folder / name


def smplx_extras(nv: int) -> dict[str, np.ndarray]:
    """Keys real SMPL-X files hold beyond SMPL's (hand PCA, face landmarks); unused by skinfree."""
    return {"hands_componentsl": np.eye(45), "hands_componentsr": np.eye(45), "hands_meanl": np.zeros(45),
            "hands_meanr": np.zeros(45), "lmk_faces_idx": np.zeros(51, np.int64),
            "lmk_bary_coords": np.full((51, 3), 1 / 3)}


def write_smpl_chumpy_pkl(path: Path, **kw) -> Path:
    """Write the model the way the original SMPL .pkl files are: chumpy arrays and a scipy sparse
    J_regressor, pickled by py2-era protocol 2. chumpy is not installed: stand-in classes with chumpy's and
    scipy's module names are pickled (the reader must treat them as data, never import them)."""
    import scipy.sparse as sp

    arrays = make_model_arrays(**kw)
    mod = types.ModuleType("chumpy.ch")

    class Ch:  # chumpy pickles a Ch as its __dict__, the value under "x"
        def __init__(self, x):
            self.x = x
            self._dirty_vars = set()

        def __reduce_ex__(self, protocol):
            import copyreg

            return (copyreg.__newobj__, (type(self),), dict(self.__dict__))

    Ch.__module__ = "chumpy.ch"
    Ch.__qualname__ = "Ch"
    mod.Ch = Ch
    saved = {k: sys.modules.get(k) for k in ("chumpy", "chumpy.ch")}
    sys.modules["chumpy"] = types.ModuleType("chumpy")
    sys.modules["chumpy.ch"] = mod
    try:
        data = {k: (Ch(v) if k in ("v_template", "shapedirs", "posedirs", "weights") else v)
                for k, v in arrays.items()}
        data["J_regressor"] = sp.csc_matrix(arrays["J_regressor"])
        data["bs_style"] = "lbs"
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_bytes(pickle.dumps(data, protocol=2))
    finally:
        for k, v in saved.items():
            if v is None:
                sys.modules.pop(k, None)
            else:
                sys.modules[k] = v
    return path


# ------------------------------------------------------------------ synthetic simulated-garment sequences
def smpl_motion(num_frames: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """A walking-like SMPL motion: (T, 24, 3) axis-angle poses and (T, 3) translation, SMPL's y-up frame."""
    rng = np.random.default_rng(seed)
    t = np.arange(num_frames) / 30.0
    ph = rng.uniform(0, 2 * np.pi)
    a = 0.3 + 0.15 * rng.random()
    s = np.sin(2 * np.pi * 1.2 * t + ph)
    poses = np.zeros((num_frames, 24, 3))
    poses[:, 0, 1] = 0.3 * rng.standard_normal() + 0.1 * s  # global yaw about SMPL's up (y)
    poses[:, 1, 0], poses[:, 2, 0] = -a * s, a * s  # hips
    poses[:, 4, 0], poses[:, 5, 0] = a * np.maximum(s, 0), a * np.maximum(-s, 0)  # knees
    poses[:, 16, 2], poses[:, 17, 2] = -0.6 - 0.2 * s, 0.6 + 0.2 * s  # shoulders (arms down from the T-pose)
    poses[:, 9, 1] = 0.2 * s  # spine twist
    transl = np.stack([0.02 * s, 0.01 * np.abs(s), 0.8 * t + rng.uniform(-0.5, 0.5)], 1)
    return poses.astype(np.float32), transl.astype(np.float32)


def tube_garment(n_around: int = 20, n_rings: int = 8) -> tuple[np.ndarray, np.ndarray]:
    """A loose open tube around the capsule body's torso at the zero pose, in skinfree's world (z-up):
    (N, 3) vertices, (F, 3) faces."""
    from skinfree.garments.fitting import ring_grid_faces

    ang = np.linspace(0, 2 * np.pi, n_around, endpoint=False)
    z = np.linspace(0.15, -0.35, n_rings)
    v = np.array([[0.24 * np.cos(a), 0.19 * np.sin(a), h] for h in z for a in ang])
    return v.astype(np.float32), ring_grid_faces(n_around, n_rings)


def garment_sequence(body, poses: np.ndarray, transl: np.ndarray, shape: np.ndarray,
                     rest: np.ndarray) -> np.ndarray:
    """(T, N, 3) "simulated" garment in SMPL's model frame: the rest garment skinned by its nearest body
    vertex plus a travelling wave, as a cloth simulator would leave it around the body."""
    import torch

    from skinfree.body.smpl_body import MODEL_TO_WORLD
    from skinfree.body.skinning import lbs, nearest_skinning_weights, skinning_transforms

    root = transl @ MODEL_TO_WORLD.T
    out = body.forward(torch.from_numpy(poses), torch.from_numpy(root), shape)
    rest_body = body.forward(torch.zeros(1, 24, 3), None, shape)
    w = nearest_skinning_weights(rest, rest_body.vertices[0].numpy(), body.skinning_weights)
    v = lbs(torch.from_numpy(rest), torch.from_numpy(w), skinning_transforms(out.bone_transforms,
                                                                           rest_body.bone_transforms[0])).numpy()
    t = np.arange(len(poses))[:, None]
    v[..., 0] += 0.01 * np.sin(0.5 * t + 8 * rest[None, :, 2])
    return (v @ MODEL_TO_WORLD).astype(np.float32)  # world -> SMPL's model frame


def write_vto_folder(folder: Path, body, sequences=(("shape00", "01_01"), ("shape00", "02_04"),
                                                     ("shape01", "01_01")), frames: int = 10) -> list[Path]:
    """VTO-format ``tshirt_<subject>_<sequence>.pkl`` files (plain dicts of numpy arrays, protocol 2)."""
    folder.mkdir(parents=True, exist_ok=True)
    rest, faces = tube_garment()
    paths = []
    for k, (subject, seq) in enumerate(sequences):
        shape = np.zeros(10, np.float32)
        shape[0] = 0.0 if subject == "shape00" else 1.0
        poses, transl = smpl_motion(frames, seed=k)
        verts = garment_sequence(body, poses, transl, shape, rest)
        d = {"shapes": np.tile(shape, (frames, 1)), "poses": np.concatenate([poses.reshape(frames, 72), transl], 1),
             "vertices": verts, "faces": faces.astype(np.int32), "sequence": seq, "subject": subject,
             "conf": {"frame_time": 1 / 30, "frame_steps": 4, "cloths": [{"mesh": "tshirt.obj"}]}}
        p = folder / f"tshirt_{subject}_{seq}.pkl"
        p.write_bytes(pickle.dumps(d, protocol=2))
        paths.append(p)
    return paths


def write_cloth3d_folder(root: Path, body, samples=("01_01_s0", "02_04_s1", "05_20_s2"), frames: int = 8,
                         gender: int = 0) -> list[Path]:
    """CLOTH3D-format sequence folders: ``info.mat`` + ``Tshirt.obj`` + ``Tshirt.pc16``. The scene is stored
    z-up (the bodies' global orientation stands them along z) as in CLOTH3D's renders; the pc16 and obj hold
    vertices relative to the body root (``trans``), the body being ``smpl(pose) - J0 + trans``."""
    import scipy.io
    import struct

    import roma
    import torch

    from skinfree.body.smpl_body import MODEL_TO_WORLD as M

    rest_world, faces = tube_garment()
    rest_model = rest_world @ M  # world -> SMPL's model frame
    out = []
    for k, name in enumerate(samples):
        folder = root / name
        folder.mkdir(parents=True, exist_ok=True)
        shape = np.zeros(10, np.float32)
        shape[1] = 0.5 * k
        poses, t = smpl_motion(frames, seed=10 + k)
        garment_y = garment_sequence(body, poses, t, shape, rest_world)  # y-up, model frame
        j0 = body.model_frame(torch.zeros(1, 24, 3), shape)[3][0].numpy()
        # the whole scene turned z-up (a +90 degree turn about x is MODEL_TO_WORLD)
        pz = poses.copy()
        g = roma.rotvec_to_rotmat(torch.from_numpy(poses[:, 0]).double())
        pz[:, 0] = roma.rotmat_to_rotvec(torch.from_numpy(M).double() @ g).numpy()
        trans = (j0 + t) @ M.T  # = transl_z + J0
        garment_z = garment_y @ M.T
        pc = (garment_z - trans[:, None]).astype(np.float16)
        scipy.io.savemat(folder / "info.mat", {
            "poses": pz.reshape(frames, 72).T, "shape": shape, "trans": trans.T, "gender": gender, "zrot": 0.4,
            "outfit": {"Tshirt": {"fabric": "cotton", "texture": {"type": "color", "data": [1.0, 0.0, 0.0]}}}})
        obj_v = (rest_model - j0) @ M.T  # the rest mesh, root-relative, z-up
        lines = [f"v {a:.6f} {b:.6f} {c:.6f}" for a, b, c in obj_v]
        quads = [f for f in faces]  # triangles; one quad to exercise splitting
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in quads]
        (folder / "Tshirt.obj").write_text("\n".join(lines) + "\n")
        header = b"POINTCACHE2\0" + struct.pack("<iiffi", 1, pc.shape[1], 0.0, 1.0, frames)
        (folder / "Tshirt.pc16").write_bytes(header + pc.tobytes())
        out.append(folder)
    return out
