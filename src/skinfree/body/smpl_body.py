"""SMPL, SMPL+H and SMPL-X bodies through the ``smplx`` package, from model files the user names.

The model files are licensed and never shipped: ``--body smpl:/path/to/models`` (a folder holding
``SMPL_NEUTRAL.pkl`` / ``.npz``, or ``smpl/SMPL_NEUTRAL.pkl`` below it, or one named file such as
``smpl:/path/SMPL_FEMALE.pkl``); ``smplh:`` and ``smplx:`` likewise (``SMPLH_*.npz``, ``SMPLX_*.npz``).
The file is read without running code (``.npz`` without pickles; ``.pkl`` through
:func:`skinfree.safe_pickle.load_pickle`, which turns the chumpy arrays and sparse regressor of the original
SMPL files into numpy arrays, so chumpy is not needed), then handed to ``smplx.SMPL`` as its data and posed
with ``smplx.lbs`` (shape and pose blend shapes, linear blend skinning).

Conventions (those of :class:`~skinfree.body.base.BodyModel`):

* **Poses** are SMPL's own: (T, J, 3) axis-angle radians, joint 0 the global orientation, each rotation in
  SMPL's model frame; J = 24 (SMPL), 52 (SMPL+H), 55 (SMPL-X). The zero pose is SMPL's T-pose, with flat hands
  for SMPL+H / SMPL-X (the full pose is used as is: no hand PCA, no hand mean), and it is the canonical pose
  garment templates live in.
* **World frame**: SMPL's model frame is y-up and faces +z; skinfree's world is z-up and faces -y. Every
  output is rotated by :data:`MODEL_TO_WORLD` (x kept, y -> z, z -> -y), so ``(x, y, z)_smpl`` becomes
  ``(x, -z, y)``; the body's left stays +x. Rotating the output (and not the pose parameters) keeps poses
  exactly as the data sets store them.
* **Root translation** (T, 3) is in the world frame, metres: posed vertices are
  ``MODEL_TO_WORLD @ smpl(poses, shape) + root_translation``. A data set's own SMPL translation ``t`` (model
  frame) is ``MODEL_TO_WORLD @ t`` here (:meth:`SmplBody.from_model_frame` also handles z-up data).
* **Shape**: the first 10 betas (fewer if the file has fewer); the average shape is all zeros.
* **Bone transforms** W_j: the joint's world rotation at its posed location, so at the zero pose each is the
  identity rotation at the rest joint, and ``W_j(t) W_j(0)^-1`` is SMPL's own skinning transform (the
  convention of :mod:`skinfree.body.skinning`). The root transform is ``W_0(t) W_0(0)^-1``: the global
  rotation about the pelvis plus the translation, the identity at rest.
"""

from __future__ import annotations

import contextlib
import functools
import io
import os
import re
from pathlib import Path

import numpy as np
import torch

from skinfree.body.base import BodyModel, BodyOutput
from skinfree.errors import SkinfreeError
from skinfree.safe_pickle import load_pickle

# Joints of each model type (the bodies are told apart by it).
NUM_JOINTS = {"smpl": 24, "smplh": 52, "smplx": 55}
# SMPL model frame (y-up, facing +z) -> skinfree world (z-up, facing -y): x kept, y -> z, z -> -y.
MODEL_TO_WORLD = np.array([[1.0, 0.0, 0.0], [0.0, 0.0, -1.0], [0.0, 1.0, 0.0]], dtype=np.float32)
NUM_BETAS = 10
_CHUNK = 128  # frames posed at once
_PREFIX = {"smpl": "SMPL", "smplh": "SMPLH", "smplx": "SMPLX"}
_REQUIRED = ("v_template", "f", "shapedirs", "posedirs", "J_regressor", "kintree_table", "weights")
_SPEC = re.compile(r"^(smpl|smplh|smplx):(.+)$")


def is_smpl_spec(name: str) -> bool:
    """True for ``smpl:PATH``, ``smplh:PATH`` and ``smplx:PATH`` body names."""
    return bool(_SPEC.match(str(name)))


def parse_spec(name: str) -> tuple[str, Path]:
    """``"smpl:/path"`` -> ("smpl", Path("/path"))."""
    m = _SPEC.match(str(name))
    if not m:
        raise SkinfreeError(f"not an SMPL body name: {name!r} (use smpl:PATH, smplh:PATH or smplx:PATH)")
    return m.group(1), Path(os.path.expanduser(m.group(2)))


def joint_names(model_type: str) -> list[str]:
    """The joint (bone) names of ``model_type``, in pose order (smplx's names)."""
    from smplx.joint_names import JOINT_NAMES

    body = list(JOINT_NAMES[:22])
    if model_type == "smpl":
        return body + ["left_hand", "right_hand"]
    if model_type == "smplh":
        return body + list(JOINT_NAMES[25:55])
    return list(JOINT_NAMES[:55])


def resolve_model_file(model_type: str, path: Path) -> Path:
    """The model file named by ``path``: the file itself, or in a folder (or its ``<type>/`` subfolder) the
    neutral model, else the only one there.

    Raises:
        SkinfreeError: nothing there, or several candidates and no neutral one (name the file then).
    """
    if path.is_file():
        return path.resolve()
    if not path.exists():
        raise SkinfreeError(f"{_PREFIX[model_type]} model path {path} does not exist")
    prefix = _PREFIX[model_type].lower() + "_"
    found = []
    for folder in (path, path / model_type):
        if folder.is_dir():
            for p in sorted(folder.iterdir()):
                low = p.name.lower()
                ok = low.startswith(prefix) or (model_type == "smpl" and low.startswith("basicmodel_"))
                if ok and p.suffix.lower() in (".pkl", ".npz") and p.is_file():
                    found.append(p)
    if not found:
        raise SkinfreeError(f"no {_PREFIX[model_type]} model file ({_PREFIX[model_type]}_NEUTRAL.pkl / .npz) in {path}")
    neutral = [p for p in found if "neutral" in p.name.lower()]
    if neutral:
        return neutral[0].resolve()
    if len(found) == 1:
        return found[0].resolve()
    raise SkinfreeError(f"{path} holds several {_PREFIX[model_type]} models ({', '.join(p.name for p in found)}): "
                        f"name one, e.g. {model_type}:{found[0]}")


def load_model_arrays(file: Path) -> dict[str, np.ndarray]:
    """The arrays of an SMPL-family model file, read without running any code from it.

    Returns:
        {key: array} for every key of :data:`_REQUIRED` (plus whatever else the file holds as plain data).

    Raises:
        SkinfreeError: unreadable file, a key missing, or inconsistent sizes (one line naming the problem).
    """
    if file.suffix.lower() == ".npz":
        import zipfile

        if not zipfile.is_zipfile(file):
            raise SkinfreeError(f"{file} is not a readable .npz model file (not a zip archive)")
        try:
            with np.load(file, allow_pickle=False) as z:
                data = {k: z[k] for k in z.files if k in _REQUIRED or k.startswith(("hands_", "lmk_"))}
        except ValueError:  # an object array needs pickle: not accepted
            raise SkinfreeError(f"{file} holds pickled (object) arrays, which are not read; "
                                "export the model with plain numeric arrays") from None
        except Exception as e:
            raise SkinfreeError(f"{file} is not a readable .npz model file ({type(e).__name__}: {e})") from None
    elif file.suffix.lower() == ".pkl":
        data = load_pickle(file, allow_foreign=True)
        if not isinstance(data, dict):
            raise SkinfreeError(f"{file} is not an SMPL model file (it holds a {type(data).__name__}, not a dict)")
    else:
        raise SkinfreeError(f"{file}: an SMPL model file is a .pkl or an .npz")
    missing = [k for k in _REQUIRED if k not in data]
    if missing:
        raise SkinfreeError(f"{file} is not an SMPL model file: it lacks {', '.join(missing)}")
    out = {}
    for k, v in data.items():
        if k in _REQUIRED or isinstance(v, np.ndarray):
            try:
                out[k] = np.asarray(v)
            except Exception:
                raise SkinfreeError(f"{file}: {k} is not an array") from None
    v = out["v_template"]
    if v.ndim != 2 or v.shape[1] != 3 or len(v) < 4:
        raise SkinfreeError(f"{file}: v_template must be (V, 3), got {v.shape}")
    nv = len(v)
    kt = out["kintree_table"]
    if kt.ndim != 2 or kt.shape[0] != 2:
        raise SkinfreeError(f"{file}: kintree_table must be (2, J), got {kt.shape}")
    nj = kt.shape[1]
    checks = {
        "f": (out["f"].ndim == 2 and out["f"].shape[1] == 3, "(F, 3)"),
        "shapedirs": (out["shapedirs"].ndim == 3 and out["shapedirs"].shape[:2] == (nv, 3), f"({nv}, 3, S)"),
        "posedirs": (out["posedirs"].ndim == 3 and out["posedirs"].shape == (nv, 3, 9 * (nj - 1)),
                     f"({nv}, 3, {9 * (nj - 1)})"),
        "J_regressor": (out["J_regressor"].shape == (nj, nv), f"({nj}, {nv})"),
        "weights": (out["weights"].shape == (nv, nj), f"({nv}, {nj})"),
    }
    for k, (ok, want) in checks.items():
        if not ok:
            raise SkinfreeError(f"{file}: {k} must be {want} for {nv} vertices and {nj} joints, got {out[k].shape}")
    f = out["f"].astype(np.int64)
    if f.min() < 0 or f.max() >= nv:
        raise SkinfreeError(f"{file}: face indices out of range")
    for k in ("v_template", "shapedirs", "posedirs", "J_regressor", "weights"):
        if not np.isfinite(out[k]).all():
            raise SkinfreeError(f"{file}: {k} holds non-finite values")
    return out


def _rigid_inverse(m: torch.Tensor) -> torch.Tensor:
    out = torch.zeros_like(m)
    rt = m[..., :3, :3].transpose(-1, -2)
    out[..., :3, :3] = rt
    out[..., :3, 3] = -(rt @ m[..., :3, 3:])[..., 0]
    out[..., 3, 3] = 1.0
    return out


class SmplBody(BodyModel):
    """An SMPL / SMPL+H / SMPL-X body (see the module docstring for its conventions).

    Args:
        model_type: ``"smpl"``, ``"smplh"`` or ``"smplx"``.
        path: the model file, or a folder holding it (see :func:`resolve_model_file`).
        device: torch device of the model buffers.
    """

    def __init__(self, model_type: str, path: str | os.PathLike, device: str | torch.device = "cpu") -> None:
        if model_type not in NUM_JOINTS:
            raise SkinfreeError(f"unknown SMPL model type {model_type!r} (known: {', '.join(NUM_JOINTS)})")
        try:
            import smplx
            from smplx.utils import Struct
        except ImportError:
            raise SkinfreeError("SMPL bodies need the smplx package: pip install 'skinfree[smpl]'") from None
        self.model_type = model_type
        self.file = resolve_model_file(model_type, Path(path))
        data = load_model_arrays(self.file)
        nj = data["kintree_table"].shape[1]
        if nj != NUM_JOINTS[model_type]:
            other = [t for t, n in NUM_JOINTS.items() if n == nj]
            hint = f" (it looks like {other[0]}: use {other[0]}:{self.file})" if other else ""
            raise SkinfreeError(f"{self.file} has {nj} joints, a {_PREFIX[model_type]} model has "
                                f"{NUM_JOINTS[model_type]}{hint}")
        self.name = f"{model_type}:{self.file}"
        self.device = torch.device(device)
        num_betas = min(NUM_BETAS, int(data["shapedirs"].shape[-1]))
        with contextlib.redirect_stdout(io.StringIO()):  # smplx prints a note about 10-beta models
            # smplx.SMPL reads any SMPL-family model from its arrays; posing uses the full pose below
            model = smplx.SMPL(str(self.file), data_struct=Struct(**data), num_betas=num_betas,
                               create_betas=False, create_global_orient=False, create_body_pose=False,
                               create_transl=False)
        model = model.to(self.device).eval()
        self._model = model
        self._num_betas = num_betas
        self._faces = model.faces_tensor.detach().to(torch.int64).cpu()
        w = model.lbs_weights.detach().float().cpu().clamp_min(0)
        self._weights = w / w.sum(1, keepdim=True).clamp_min(1e-12)
        self._bones = joint_names(model_type)
        self._parents = [int(p) for p in model.parents.cpu()]
        self._m2w = torch.as_tensor(MODEL_TO_WORLD, device=self.device)

    # -- BodyModel -------------------------------------------------------------------------------
    @property
    def shape_names(self) -> list[str]:
        return [f"beta{i}" for i in range(self._num_betas)]

    @property
    def bone_parents(self) -> list[int]:
        """Parent index of each bone, -1 for the root."""
        return self._parents

    @property
    def gender(self) -> str | None:
        """``"female"``, ``"male"`` or ``"neutral"`` when the file name says so, else None."""
        low = self.file.name.lower()
        for g, keys in (("female", ("female", "_f_")), ("male", ("male", "_m_")), ("neutral", ("neutral",))):
            if any(k in low for k in keys):
                return g
        return None

    def default_shape(self) -> np.ndarray:
        return np.zeros(self._num_betas, dtype=np.float32)

    def _betas(self, shape, batch: int) -> torch.Tensor:
        s = self.default_shape() if shape is None else shape
        s = torch.as_tensor(np.asarray(s, dtype=np.float32) if not torch.is_tensor(s) else s, dtype=torch.float32)
        if s.shape != (self._num_betas,):
            raise SkinfreeError(f"{self.model_type} shape must have {self._num_betas} betas, got {tuple(s.shape)}")
        if not torch.isfinite(s).all():
            raise SkinfreeError("body shape holds non-finite values")
        return s.to(self.device).expand(batch, -1)

    def _check_poses(self, poses) -> torch.Tensor:
        p = torch.as_tensor(poses, dtype=torch.float32, device=self.device)
        if p.ndim != 3 or p.shape[1:] != (len(self._bones), 3):
            raise SkinfreeError(
                f"{self.model_type} poses must be (T, {len(self._bones)}, 3) axis-angle, got {tuple(p.shape)}")
        if not torch.isfinite(p).all():
            raise SkinfreeError("poses hold non-finite values")
        return p

    @torch.no_grad()
    def model_frame(self, poses, shape=None) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor, torch.Tensor]:
        """Pose the body in SMPL's own model frame (y-up), without translation.

        Args:
            poses: (T, J, 3) axis-angle radians.
            shape: (S,) betas.

        Returns:
            vertices (T, V, 3), posed joints (T, J, 3), SMPL's relative joint transforms A (T, J, 4, 4) and
            rest joints (J, 3), all float32 metres in the model frame.
        """
        from smplx.lbs import batch_rigid_transform, batch_rodrigues, blend_shapes, lbs, vertices2joints

        p = self._check_poses(poses)
        t = p.shape[0]
        betas = self._betas(shape, t)
        m = self._model
        verts, _ = lbs(betas, p.reshape(t, -1), m.v_template, m.shapedirs, m.posedirs, m.J_regressor,
                       m.parents, m.lbs_weights, pose2rot=True)
        rest_j = vertices2joints(m.J_regressor, m.v_template[None] + blend_shapes(betas[:1], m.shapedirs))
        rot = batch_rodrigues(p.reshape(-1, 3)).reshape(t, -1, 3, 3)
        posed_j, rel = batch_rigid_transform(rot, rest_j.expand(t, -1, -1), m.parents, dtype=torch.float32)
        return verts, posed_j, rel, rest_j[0]

    def forward(self, poses, root_translation=None, shape=None) -> BodyOutput:
        p = self._check_poses(poses)
        t = p.shape[0]
        tr = torch.zeros(t, 3, device=self.device)
        if root_translation is not None:
            tr = torch.as_tensor(root_translation, dtype=torch.float32, device=self.device)
            if tr.shape != (t, 3):
                raise SkinfreeError(f"root_translation must be ({t}, 3), got {tuple(tr.shape)}")
        if t > _CHUNK:  # smplx's skinning holds (T, V, 4, 4): bound the memory of long sequences
            parts = [self.forward(p[i : i + _CHUNK], tr[i : i + _CHUNK], shape) for i in range(0, t, _CHUNK)]
            return BodyOutput(*(torch.cat([getattr(o, k) for o in parts]) for k in
                                ("vertices", "bone_transforms", "root_transform")))
        verts, posed_j, rel, rest_j = self.model_frame(p, shape)
        r = self._m2w
        bones = torch.zeros_like(rel)
        bones[..., :3, :3] = r @ rel[..., :3, :3] @ r.T  # world rotation, the identity at the zero pose
        bones[..., :3, 3] = posed_j @ r.T + tr[:, None]
        bones[..., 3, 3] = 1.0
        rest0 = torch.eye(4, device=self.device)
        rest0[:3, 3] = r @ rest_j[0]
        return BodyOutput(
            vertices=(verts @ r.T + tr[:, None]).contiguous(),
            bone_transforms=bones,
            root_transform=bones[:, 0] @ _rigid_inverse(rest0),
        )

    # -- data sets in SMPL's own frame -----------------------------------------------------------
    def detect_up_axis(self, poses, shape=None) -> str:
        """``"y"`` or ``"z"``: which model-frame axis points from the pelvis to the head in the first pose.

        SMPL data are y-up unless their global orientation already stands the body up along z (CLOTH3D).
        """
        _, j, _, _ = self.model_frame(torch.as_tensor(poses[:1]), shape)
        up = (j[0, self._bones.index("head")] - j[0, 0]).cpu().numpy()
        axis = int(np.argmax(np.abs(up)))
        if axis == 1 and up[1] > 0:
            return "y"
        if axis == 2 and up[2] > 0:
            return "z"
        raise SkinfreeError(f"cannot tell the data's up axis: the first frame's pelvis-to-head direction is "
                            f"{np.round(up / max(np.linalg.norm(up), 1e-9), 2).tolist()}; pass --up y or --up z")

    def data_to_world(self, up_axis: str) -> np.ndarray:
        """(3, 3) rotation from a data set's frame to the world: :data:`MODEL_TO_WORLD` for y-up data, the
        identity for z-up data (already skinfree's axes)."""
        if up_axis == "y":
            return MODEL_TO_WORLD.copy()
        if up_axis == "z":
            return np.eye(3, dtype=np.float32)
        raise SkinfreeError(f"up axis must be y or z, got {up_axis!r}")

    def from_model_frame(self, poses: np.ndarray, transl: np.ndarray, shape: np.ndarray | None,
                         up_axis: str = "y") -> tuple[np.ndarray, np.ndarray]:
        """SMPL parameters of a data set -> this body's (poses, world root translation).

        The data's bodies are ``smpl(poses, shape) + transl`` in the data's frame, whose axes map to the world
        by :meth:`data_to_world` (M). For y-up data only the translation changes (``M @ transl``); for z-up data
        the global orientation G is also turned into ``MODEL_TO_WORLD^T M G``, and the translation
        compensates the pelvis: ``M (J0 + transl) - MODEL_TO_WORLD J0`` (J0: the rest pelvis of ``shape``).

        Args:
            poses: (T, J, 3) axis-angle radians.
            transl: (T, 3) metres, data frame.
            shape: (S,) betas.
            up_axis: ``"y"`` or ``"z"``.

        Returns:
            (poses (T, J, 3), root_translation (T, 3)) float32, so that :meth:`forward` gives the data's bodies
            rotated into the world (``M @ v``).
        """
        import roma

        p = np.asarray(poses, np.float32).copy()
        tr = np.asarray(transl, np.float64)
        m = self.data_to_world(up_axis).astype(np.float64)
        if up_axis == "y":
            return p, (tr @ m.T).astype(np.float32)
        r = MODEL_TO_WORLD.astype(np.float64)
        g = roma.rotvec_to_rotmat(torch.as_tensor(p[:, 0], dtype=torch.float64))
        g2 = torch.as_tensor(r.T @ m, dtype=torch.float64) @ g
        p[:, 0] = roma.rotmat_to_rotvec(g2).numpy().astype(np.float32)
        j0 = self.model_frame(torch.zeros(1, len(self._bones), 3), shape)[3][0].double().cpu().numpy()
        root = (j0 + tr) @ m.T - r @ j0
        return p, root.astype(np.float32)


@functools.lru_cache(maxsize=4)
def _cached(model_type: str, file: str, mtime: float, device: str) -> SmplBody:
    return SmplBody(model_type, file, device)


def get_smpl_body(name: str, device: str = "cpu") -> SmplBody:
    """The SMPL-family body called ``name`` (``smpl:PATH``...); one instance per model file and process."""
    model_type, path = parse_spec(name)
    if model_type not in NUM_JOINTS:
        raise SkinfreeError(f"unknown SMPL model type {model_type!r}")
    file = resolve_model_file(model_type, path)
    return _cached(model_type, str(file), file.stat().st_mtime, str(device))
