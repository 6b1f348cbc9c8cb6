"""Direct 3D regressors of garment positions and normals (paper Table "Variants with IT": 3D MLP, 3D GCN).

Both work in the body frame (:mod:`skinfree.geometry.frames`: the body's global rotation and translation
removed), predict per-vertex offsets from the template and normals, and use no skinning:

- ``mlp3d``: rotation-6D pose features (+ body shape) -> MLP -> ``N x (3 + 3)`` (position offset, normal).
- ``gcn3d``: per-vertex inputs (template position and normal; the body-frame displacement of the nearest
  body vertex when ``body_features``; a learned code of the pose) -> residual graph convolutions over the
  garment mesh ``H <- H + W2 act(A_hat LN(H) W1)`` with ``A_hat = D^-1 (A + I)`` -> ``(3 + 3)`` per
  vertex, smoothed by ``output_smoothing`` passes of ``A_hat``.

The loss is ``|dp|^2 / sigma^2 + normal_weight * |dn|^2`` per vertex (``sigma``: the spread of the
training offsets). The regressed normals can be fused into the positions by a short 3D optimisation
(``normal_fusion_steps``; the 3D counterpart of the paper's normal fusion: normal agreement + edge lengths
+ displacement regularisation). It is off by default: on the demo dataset 50-100 Adam steps raised the
mlp3d test RMSE from 2.11 mm to 2.13-3.54 mm and its STED from 0.005 to 0.010-0.135 (the gcn3d's alike).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import ClassVar

import numpy as np
import torch
from torch import nn

from skinfree.baselines.common import (MLP, PreparedClip, RegressorConfig, Standardizer, TorchBaseline, check_motion,
                                       shapes_vary, template_buffers, template_from_buffers, template_meta,
                                       template_shape, train_adam)
from skinfree.baselines.lbs import motion_features
from skinfree.baselines.store import clear_train_state
from skinfree.body import get_body
from skinfree.body.skinning import garment_bones, nearest_skinning_weights
from skinfree.data.dataset import GarmentDataset
from skinfree.errors import SkinfreeError
from skinfree.fusion.losses import displacement_loss, edge_loss
from skinfree.garments.fitting import CanonicalBody
from skinfree.geometry.frames import from_body_frame, to_body_frame
from skinfree.geometry.mesh import mesh_edges, vertex_normals


@dataclass
class Regress3DConfig(RegressorConfig):
    """Settings shared by ``mlp3d`` and ``gcn3d`` (defaults train in about a minute on 2 CPU cores).

    Attributes:
        hidden: MLP width (mlp3d) or graph feature channels (gcn3d).
        layers: hidden MLP layers (mlp3d) or graph-convolution blocks (gcn3d).
        pose_code: size of the learned pose code fed to every vertex (gcn3d).
        body_features: give each vertex the body-frame displacement of its nearest body vertices (gcn3d).
        anchors: how many nearest body vertices (inverse-distance weighted) make that displacement.
        output_smoothing: parameter-free ``A_hat`` smoothing passes over the gcn3d outputs.
        normal_weight: weight of the normal term of the loss.
        normal_fusion_steps: Adam steps fusing the predicted normals into the positions (0: none).
        fusion_lr, fusion_edge_weight, fusion_reg_weight: that optimisation's step size and weights
            (the paper's lambda_e and lambda_rv).
        The training settings (steps, batch_size, lr, weight_decay, use_shape, seed) are :class:`RegressorConfig`'s.
    """

    _label: ClassVar[str] = "3D regressor config"
    pose_code: int = 32
    body_features: bool = True
    anchors: int = 8
    output_smoothing: int = 2
    normal_weight: float = 1.0
    normal_fusion_steps: int = 0
    fusion_lr: float = 1e-3
    fusion_edge_weight: float = 100.0
    fusion_reg_weight: float = 0.02

    def validate(self) -> None:
        super().validate()
        if self.normal_weight < 0 or self.normal_fusion_steps < 0:
            raise SkinfreeError("3D regressor config: normal_weight and normal_fusion_steps must be >= 0")


@dataclass
class GCN3DConfig(Regress3DConfig):
    """gcn3d defaults: a narrower, deeper network with small batches (its cost scales with N x hidden^2)."""

    hidden: int = 64
    layers: int = 4
    batch_size: int = 8
    steps: int = 600
    lr: float = 1e-3


def body_anchors(garment_vertices: np.ndarray, body_vertices: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """The ``k`` nearest body vertices of each garment vertex and inverse-distance weights (rows sum to 1).

    Returns (N, k) int64 indices and (N, k) float32 weights. Several anchors make the per-vertex body
    displacement a smooth field (one nearest vertex jumps between neighbouring garment vertices).
    """
    from scipy.spatial import cKDTree

    d, i = cKDTree(np.asarray(body_vertices, np.float64)).query(np.asarray(garment_vertices, np.float64), k=k)
    d, i = np.asarray(d).reshape(len(garment_vertices), k), np.asarray(i).reshape(len(garment_vertices), k)
    w = 1.0 / np.maximum(d, 1e-4)
    return i.astype(np.int64), (w / w.sum(1, keepdims=True)).astype(np.float32)


def normalized_adjacency(faces: np.ndarray, n: int) -> torch.Tensor:
    """``D^-1 (A + I)`` of the mesh graph (the mean over each vertex's closed 1-ring), sparse (N, N) float32.

    Row-normalised rather than the symmetric ``D^-1/2 (A + I) D^-1/2``: the symmetric form scales a constant
    field by degree-dependent factors, which showed as vertex-to-vertex roughness in the regressed meshes.
    """
    e = mesh_edges(np.asarray(faces, np.int64))
    rows = np.concatenate([e[:, 0], e[:, 1], np.arange(n)])
    cols = np.concatenate([e[:, 1], e[:, 0], np.arange(n)])
    deg = np.bincount(rows, minlength=n).astype(np.float64)
    vals = 1.0 / deg[rows]
    idx = torch.from_numpy(np.stack([rows, cols]))
    return torch.sparse_coo_tensor(idx, torch.from_numpy(vals.astype(np.float32)), (n, n),
                                   check_invariants=True).coalesce()


def graph_conv(adj: torch.Tensor, h: torch.Tensor) -> torch.Tensor:
    """``A_hat @ h`` for a batch ``h`` (B, N, C) and a sparse (N, N) ``adj``."""
    b, n, c = h.shape
    out = torch.sparse.mm(adj, h.permute(1, 0, 2).reshape(n, b * c))
    return out.reshape(n, b, c).permute(1, 0, 2)


class GraphBlock(nn.Module):
    """Residual graph convolution ``h + W2 SiLU(A_hat (LN(h) W1))``."""

    def __init__(self, c: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(c)
        self.w1 = nn.Linear(c, c)
        self.w2 = nn.Linear(c, c)

    def forward(self, h: torch.Tensor, adj: torch.Tensor) -> torch.Tensor:
        return h + self.w2(torch.nn.functional.silu(graph_conv(adj, self.w1(self.norm(h)))))


class MeshGCN(nn.Module):
    """Per-vertex inputs + a global pose code -> graph blocks -> per-vertex (3 + 3) outputs."""

    def __init__(self, d_vertex: int, d_pose: int, hidden: int, layers: int, pose_code: int,
                 adj: torch.Tensor, smooth: int = 2) -> None:
        super().__init__()
        self.smooth = smooth
        self.adj = adj  # not a parameter; rebuilt from the stored faces on load
        self.pose_in = Standardizer(d_pose)
        self.vert_in = Standardizer(d_vertex)
        self.pose_mlp = MLP(d_pose, pose_code, hidden, 1)
        nn.init.normal_(self.pose_mlp.net[-1].weight, std=0.02)  # the pose code must not start dead
        self.inp = nn.Linear(d_vertex + pose_code, hidden)
        self.blocks = nn.ModuleList(GraphBlock(hidden) for _ in range(layers))
        self.out = nn.Linear(hidden + d_vertex + pose_code, 6)  # skip from the inputs: linear maps are free
        nn.init.zeros_(self.out.weight)
        nn.init.zeros_(self.out.bias)

    def forward(self, pose: torch.Tensor, vert: torch.Tensor) -> torch.Tensor:
        """pose (B, D) and vert (B, N, Dv) -> (B, N, 6)."""
        code = self.pose_mlp(self.pose_in(pose))
        x = torch.cat([self.vert_in(vert), code[:, None].expand(-1, vert.shape[1], -1)], -1)
        h = self.inp(x)
        for blk in self.blocks:
            h = blk(h, self.adj)
        y = self.out(torch.cat([h, x], -1))
        for _ in range(self.smooth):  # low-pass: pointwise inputs (normals) vary from vertex to vertex
            y = graph_conv(self.adj, y)
        return y


class PoseMLP(nn.Module):
    """Pose features -> MLP -> (N, 6)."""

    def __init__(self, d_pose: int, n: int, hidden: int, layers: int) -> None:
        super().__init__()
        self.pose_in = Standardizer(d_pose)
        self.mlp = MLP(d_pose, 6 * n, hidden, layers)
        self.n = n

    def forward(self, pose: torch.Tensor, vert: torch.Tensor | None = None) -> torch.Tensor:
        return self.mlp(self.pose_in(pose)).view(len(pose), self.n, 6)


def fuse_normals_3d(positions: torch.Tensor, normals: torch.Tensor, faces: torch.Tensor, rest_vertices: torch.Tensor,
                    steps: int, lr: float = 1e-3, edge_weight: float = 100.0, reg_weight: float = 0.02
                    ) -> torch.Tensor:
    """Move vertices so that their normals follow predicted ones (3D analogue of the paper's normal fusion).

    Minimises ``mean_i |n_i(V) - nhat_i|^2 + edge_weight * L_e(V) + reg_weight * sum_i |V_i - P_i|^2``.

    Args:
        positions: (B, N, 3) initial (regressed) positions, metres.
        normals: (B, N, 3) predicted unit normals.
        faces: (F, 3) triangles; rest_vertices: (N, 3) template (rest edge lengths).

    Returns:
        (B, N, 3) fused positions.
    """
    if steps <= 0:
        return positions
    f = torch.as_tensor(faces, dtype=torch.long)
    e = mesh_edges(f)
    rest = (rest_vertices[e[:, 0]] - rest_vertices[e[:, 1]]).norm(dim=-1)
    target = normals / normals.norm(dim=-1, keepdim=True).clamp_min(1e-12)
    v = positions.detach().clone().requires_grad_(True)
    opt = torch.optim.Adam([v], lr=lr)
    with torch.enable_grad():
        for _ in range(steps):
            n = vertex_normals(v, f)
            loss = (((n - target) ** 2).sum(-1).mean(-1) + edge_weight * edge_loss(v, e, rest)
                    + reg_weight * displacement_loss(v, positions)).sum()
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
    return v.detach()


@dataclass
class _Data:
    pose: torch.Tensor  # (F, D)
    vert: torch.Tensor | None  # (F, N, Dv) per-vertex inputs (gcn3d)
    base: torch.Tensor  # (F, N, 3) body-frame template
    base_n: torch.Tensor  # (F, N, 3) body-frame template normals
    pos: torch.Tensor  # (F, N, 3) body-frame simulated garment
    nrm: torch.Tensor  # (F, N, 3) its normals


class _Regress3D(TorchBaseline):
    config_class = Regress3DConfig
    graph: bool = False

    # -- shared geometry -----------------------------------------------------------------------------
    def _setup(self, body, tpl, anchors: np.ndarray | None = None, anchor_w: np.ndarray | None = None) -> None:
        self.body, self.template = body, tpl
        self.canon = CanonicalBody(body, tpl)
        self.faces = torch.from_numpy(tpl.faces)
        if anchors is None:
            rest = self.canon.rest(template_shape(tpl, body)).vertices[0].numpy()
            anchors, anchor_w = body_anchors(tpl.vertices, rest, self.config.anchors)
        self.anchors = torch.as_tensor(anchors, dtype=torch.long)
        self.anchor_w = torch.as_tensor(anchor_w, dtype=torch.float32)

    def _frame_inputs(self, poses, bo, shape: np.ndarray, use_shape: bool, bones: np.ndarray):
        """Pose features, per-vertex inputs, body-frame template and its normals for frames of one shape."""
        t = len(poses)
        rest = self.canon.rest(shape)
        c0 = torch.from_numpy(np.asarray(self.canon.template_vertices(shape), np.float32))
        base = to_body_frame(c0, rest.root_transform[0])
        base_n = vertex_normals(base, self.faces)
        pose = motion_features(poses, bones, shape if use_shape else None)
        vert = None
        if self.graph:
            parts = [base.expand(t, -1, -1), base_n.expand(t, -1, -1)]
            if self.config.body_features:
                b_t = to_body_frame(bo.vertices, bo.root_transform)[:, self.anchors]
                b_0 = to_body_frame(rest.vertices, rest.root_transform)[:, self.anchors]
                parts.append(((b_t - b_0) * self.anchor_w[..., None]).sum(-2))
            vert = torch.cat(parts, -1)
        return pose, vert, base.expand(t, -1, -1), base_n.expand(t, -1, -1)

    def _make_net(self, d_pose: int, d_vertex: int) -> nn.Module:
        cfg, n = self.config, self.template.num_vertices
        if self.graph:
            adj = normalized_adjacency(self.template.faces, n)
            return MeshGCN(d_vertex, d_pose, cfg.hidden, cfg.layers, cfg.pose_code, adj, cfg.output_smoothing)
        return PoseMLP(d_pose, n, cfg.hidden, cfg.layers)

    def _build(self) -> None:
        tpl = template_from_buffers(self.buffers, self.meta)
        self._setup(get_body(self.meta["body"]), tpl, self.buffers["anchors"].numpy(),
                    self.buffers["anchor_weights"].numpy())
        self.bones = self.buffers["bones"].numpy()
        self.net = self._make_net(int(self.meta["num_features"]), int(self.meta["vertex_features"]))
        self.sigma = float(self.meta["sigma"])

    def _outputs(self, pose, vert, base, base_n) -> tuple[torch.Tensor, torch.Tensor]:
        y = self.net(pose, vert)
        p = base + y[..., :3] * self.sigma
        n = base_n + y[..., 3:]
        return p, n

    # -- training ------------------------------------------------------------------------------------
    default_out = "baseline_3d"

    def _train(self, dataset: GarmentDataset, template: str, cfg: Regress3DConfig, clips: list[PreparedClip],
               digest: str, out_dir: Path, progress: bool) -> None:
        body, tpl = dataset.body(), dataset.template(template)
        self.config = cfg
        self._setup(body, tpl)
        rest = self.canon.rest(template_shape(tpl, body)).vertices[0].numpy()
        w = nearest_skinning_weights(tpl.vertices, rest, body.skinning_weights)
        self.bones = garment_bones(w, getattr(body, "bone_parents", None))
        use_shape = shapes_vary(clips) if cfg.use_shape is None else cfg.use_shape
        data = self._gather(clips, use_shape)
        sigma = max(float((data.pos - data.base).std()), 1e-4)
        self.sigma = sigma
        d_v = 0 if data.vert is None else data.vert.shape[-1]
        net = self._make_net(data.pose.shape[1], d_v)
        net.pose_in.fit(data.pose)
        if data.vert is not None:
            net.vert_in.fit(data.vert.reshape(-1, d_v))
        self.net = net
        f = len(data.pose)

        def loss_fn(gen: torch.Generator) -> torch.Tensor:
            i = torch.randint(0, f, (min(cfg.batch_size, f),), generator=gen)
            p, n = self._outputs(data.pose[i], None if data.vert is None else data.vert[i], data.base[i],
                                 data.base_n[i])
            lp = ((p - data.pos[i]) ** 2).sum(-1).mean() / sigma ** 2
            ln = ((n - data.nrm[i]) ** 2).sum(-1).mean()
            return lp + cfg.normal_weight * ln

        losses = train_adam(net, loss_fn, steps=cfg.steps, lr=cfg.lr, weight_decay=cfg.weight_decay,
                            out_dir=out_dir, digest=digest, seed=cfg.seed, progress=progress, desc=self.name)
        self.meta = {**template_meta(tpl), "body": body.name, "digest": digest, "use_shape": bool(use_shape),
                     "num_features": int(data.pose.shape[1]), "vertex_features": int(d_v), "sigma": sigma,
                     "bones": [body.bone_names[b] for b in self.bones], "train_clips": [c.clip_id for c in clips],
                     "loss_start": float(np.mean(losses[:10])) if losses else None,
                     "final_loss": float(np.mean(losses[-50:])) if losses else None}
        self.buffers = {**template_buffers(tpl), "anchors": self.anchors, "anchor_weights": self.anchor_w,
                        "bones": torch.from_numpy(self.bones)}
        with torch.no_grad():
            p, _ = self._outputs(data.pose, data.vert, data.base, data.base_n)
        self.meta["train_rmse_mm"] = float(((p - data.pos) ** 2).sum(-1).mean().sqrt()) * 1000
        self.save(out_dir)
        clear_train_state(out_dir)

    def _gather(self, clips: list[PreparedClip], use_shape: bool) -> _Data:
        parts: list[list[torch.Tensor]] = [[] for _ in range(6)]
        for c in clips:
            pose, vert, base, base_n = self._frame_inputs(c.poses, c.body, c.body_shape, use_shape, self.bones)
            g = to_body_frame(torch.from_numpy(c.garment), c.body.root_transform)
            for k, v in enumerate((pose, vert, base, base_n, g, vertex_normals(g, self.faces))):
                parts[k].append(v)
        cat = [None if p[0] is None else torch.cat(p) for p in parts]
        return _Data(*cat)

    # -- inference -----------------------------------------------------------------------------------
    @torch.no_grad()
    def predict(self, poses, root_translation, body_shape, chunk: int = 64) -> np.ndarray:
        """(T, N, 3) float32 world-frame garment vertices, metres, for a motion (see :class:`Baseline`)."""
        self._require_trained()
        p, tr, s = check_motion(self.body, poses, root_translation, body_shape)
        bo = self.body.forward(p, tr, s)
        out = []
        for a in range(0, len(p), chunk):
            sl = slice(a, a + chunk)
            sub = type(bo)(bo.vertices[sl], bo.bone_transforms[sl], bo.root_transform[sl])
            pose, vert, base, base_n = self._frame_inputs(p[sl], sub, s, self.meta["use_shape"], self.bones)
            pos, nrm = self._outputs(pose, vert, base, base_n)
            pos = fuse_normals_3d(pos, nrm, self.faces, base[0], self.config.normal_fusion_steps,
                                  self.config.fusion_lr, self.config.fusion_edge_weight, self.config.fusion_reg_weight)
            out.append(from_body_frame(pos, sub.root_transform))
        return torch.cat(out).numpy().astype(np.float32)


class MLP3DBaseline(_Regress3D):
    """3D MLP: pose -> all vertex positions and normals at once (body frame)."""

    name = "mlp3d"
    graph = False


class GCN3DBaseline(_Regress3D):
    """3D GCN over the garment mesh graph: per-vertex inputs + pose code -> positions and normals."""

    name = "gcn3d"
    graph = True
    config_class = GCN3DConfig
