"""3D multimodal fusion (paper §3.3): transferred position + normal images -> deformed garment vertices.

Two stages, each an Adam optimisation of all vertices of a batch of frames at once:

1. Initialisation: visible vertices read the position images, hidden ones are interpolated from the closest
   front/back visible vertices (:mod:`skinfree.fusion.init`), then ``L_e + lambda_rv L_rv`` (edge lengths of
   the template; displacement of the visible vertices from their reading) is minimised.
2. Normal fusion: ``L_r + lambda_rn L_rn + lambda_e L_e + lambda_rv L_rv + lambda_c L_c`` (rendered vs
   transferred normals; normal consistency over edges; edge lengths; displacement of all vertices from the
   stage-1 result; penetration of the posed body).

Losses are per frame and summed over the batch, and Adam is per coordinate, so a frame's result does not
depend on which other frames share its batch. Images are decoded: positions in metres, normals unit, in the
normalised body frame (the caller decodes the network's RGB).
"""

from __future__ import annotations

import os
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Callable, Literal, Sequence

import numpy as np
import torch

from skinfree.config import apply_overrides, config_from_dict, config_to_dict, read_yaml_mapping
from skinfree.errors import SkinfreeError
from skinfree.fusion import losses as L
from skinfree.fusion.init import InitPlan, initial_positions, make_init_plan
from skinfree.fusion.linear import LinearFusion
from skinfree.geometry.mesh import mesh_edges, vertex_normals
from skinfree.geometry.sdf import BodySDF
from skinfree.render.raster import TemplateRaster
from skinfree.render.renderer import AttributeRenderer

#: lambda_rn by garment type when the config leaves it unset (paper: 0.001 for t-shirts, 0.01 otherwise).
LAMBDA_RN_DEFAULTS = {"tshirt": 0.001}
LAMBDA_RN_OTHER = 0.01

#: Ablation presets (paper Table 4): which stages and terms run.
PRESETS: dict[str, dict] = {
    "init": dict(use_edge_init=False, use_normal=False),
    "init+Le": dict(use_edge_init=True, use_normal=False),
    "init+Le+Lr": dict(use_edge_init=True, use_normal=True, use_reg=False, use_collision=False),
    "full": dict(use_edge_init=True, use_normal=True, use_reg=True, use_collision=True),
    "fast": dict(mode="fast"),
}

#: The preset every command predicts with unless told otherwise. The linear fusion met the switch rule on the
#: benchmark's held-out clips (RMSE 0.2-1.4 % lower than ``full``, STED 1.9-3.5x lower, inside-body 0.03-0.08 %
#: against 0.39-0.85 %) at 1/40 of the cost; ``full`` stays the paper's setting for Table 4.
DEFAULT_PRESET = "fast"


@dataclass
class FusionConfig:
    """Fusion settings (field defaults: the paper's; every command starts from :data:`DEFAULT_PRESET`).

    Attributes:
        init_steps: Adam steps of the initialisation stage (``L_e + lambda_rv L_rv``).
        fusion_steps: Adam steps of the normal-fusion stage.
        lr: Adam learning rate (metres per step, roughly).
        lr_schedule: ``"constant"`` (paper) or ``"cosine"`` (decays to 1% of ``lr`` over each stage; Adam's
            steps are about ``lr`` whatever the gradient, so a constant 1e-3 leaves ~1 mm of jitter).
        lambda_rv: weight of the displacement regulariser.
        lambda_e: weight of the edge-length loss in normal fusion.
        lambda_c: weight of the collision loss.
        lambda_rn: weight of the normal-consistency loss; None: 0.001 for t-shirts, 0.01 otherwise.
        use_edge_init: run the initialisation optimisation (off: raw readout + interpolation).
        use_normal: run the normal-fusion stage.
        use_reg: in normal fusion, include ``L_rn``, ``L_e`` and ``L_rv`` (off: normals only).
        use_collision: in normal fusion, include ``L_c`` (needs the posed body).
        min_visible_weight: a vertex is read from a view only if its pixel weights it more than this.
        readout: how visible vertices read the position images: ``"lsq"`` (least-squares inverse of the
            renderer over all covered pixels) or ``"pixel"`` (one pixel each, as in the paper); see
            :mod:`skinfree.fusion.init`.
        lsq_mu: damping of the least-squares readout towards the single-pixel reading. Small values invert
            exact images best; on images from an imperfect network, weakly supported silhouette vertices
            then amplify its errors (on three held-out clips, 0.1 lowered Hausdorff by up to 10 mm).
        sdf_sign: sign method of the body SDF (see :mod:`skinfree.geometry.sdf`).
        mode: ``"paper"`` (the two Adam stages above) or ``"fast"`` (sparse linear solves, prefactored per
            garment: :mod:`skinfree.fusion.linear`; uses the fields below, ``use_normal`` and
            ``use_collision``, and ignores the Adam settings).
        smooth: fast mode: smoothness weight of the displacement relative to the pixel data.
        smooth_order: fast mode: ``"membrane"`` or ``"bilaplacian"`` smoothness.
        normal_weight: fast mode: weight of the linear normal constraints (0: positions only).
        contact_eps: fast mode: vertices closer than this to the body (metres) are projected out to it.
        refine_steps: fast mode: Adam steps of the paper's normal-fusion stage from the linear solution
            (0: none; it uses ``lr``, ``lr_schedule`` and the lambdas).
    """

    init_steps: int = 100
    fusion_steps: int = 100
    lr: float = 1e-3
    lr_schedule: Literal["constant", "cosine"] = "constant"
    lambda_rv: float = 0.02
    lambda_e: float = 100.0
    lambda_c: float = 100.0
    lambda_rn: float | None = None
    use_edge_init: bool = True
    use_normal: bool = True
    use_reg: bool = True
    use_collision: bool = True
    min_visible_weight: float = 0.0
    readout: Literal["lsq", "pixel"] = "lsq"
    lsq_mu: float = 1e-3
    sdf_sign: Literal["cached", "winding", "normal"] = "cached"
    mode: Literal["paper", "fast"] = "paper"
    smooth: float = 0.01
    smooth_order: Literal["membrane", "bilaplacian"] = "membrane"
    normal_weight: float = 0.0
    contact_eps: float = 0.002
    refine_steps: int = 0

    def validate(self) -> None:
        for name in ("init_steps", "fusion_steps", "refine_steps"):
            if getattr(self, name) < 0:
                raise SkinfreeError(f"fusion.{name} must be >= 0, got {getattr(self, name)}")
        if not self.lr > 0:
            raise SkinfreeError(f"fusion.lr must be positive, got {self.lr}")
        for name in ("lambda_rv", "lambda_e", "lambda_c", "lambda_rn"):
            v = getattr(self, name)
            if v is not None and not (np.isfinite(v) and v >= 0):
                raise SkinfreeError(f"fusion.{name} must be a finite number >= 0, got {v}")
        if not 0 <= self.min_visible_weight < 1:
            raise SkinfreeError(f"fusion.min_visible_weight must be in [0, 1), got {self.min_visible_weight}")
        if self.lr_schedule not in ("constant", "cosine"):
            raise SkinfreeError(f"fusion.lr_schedule must be constant or cosine, got {self.lr_schedule!r}")
        if self.readout not in ("lsq", "pixel"):
            raise SkinfreeError(f"fusion.readout must be lsq or pixel, got {self.readout!r}")
        if not (np.isfinite(self.lsq_mu) and self.lsq_mu > 0):
            raise SkinfreeError(f"fusion.lsq_mu must be positive, got {self.lsq_mu}")
        if self.sdf_sign not in ("cached", "winding", "normal"):
            raise SkinfreeError(f"fusion.sdf_sign must be cached, winding or normal, got {self.sdf_sign!r}")
        if self.mode not in ("paper", "fast"):
            raise SkinfreeError(f"fusion.mode must be paper or fast, got {self.mode!r}")
        if self.smooth_order not in ("membrane", "bilaplacian"):
            raise SkinfreeError(f"fusion.smooth_order must be membrane or bilaplacian, got {self.smooth_order!r}")
        for name in ("smooth", "normal_weight", "contact_eps"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise SkinfreeError(f"fusion.{name} must be a finite number >= 0, got {v}")

    def __post_init__(self) -> None:
        self.validate()

    @classmethod
    def preset(cls, name: str, **overrides) -> "FusionConfig":
        """One of :data:`PRESETS` ("init", "init+Le", "init+Le+Lr", "full", "fast"), with ``overrides``."""
        if name not in PRESETS:
            raise SkinfreeError(f"unknown fusion preset {name!r} (known: {', '.join(PRESETS)})")
        return cls(**{**PRESETS[name], **overrides})

    @classmethod
    def from_spec(cls, spec: str | os.PathLike | None = None, overrides: Sequence[str] = ()) -> "FusionConfig":
        """Settings from a preset name (:data:`PRESETS`; None: :data:`DEFAULT_PRESET`) or a YAML file of these
        keys (at its top level or under ``fusion:``, on top of the default preset; ``mode: paper`` for the
        paper's stages), then ``fusion.KEY=VALUE`` overrides (values parsed as YAML; the ``fusion.`` prefix may
        be left out), the way training settings are given.

        Raises:
            SkinfreeError: neither a preset nor a readable YAML mapping, an unknown key, or a bad value.
        """
        name = DEFAULT_PRESET if spec is None else str(spec)
        data = config_to_dict(cls())
        if name in PRESETS:
            data.update(PRESETS[name])
        else:
            data.update(PRESETS[DEFAULT_PRESET])
            if not Path(name).is_file():
                raise SkinfreeError(f"fusion {name!r} is neither a preset ({', '.join(PRESETS)}) nor a YAML file")
            loaded = read_yaml_mapping(name, "fusion file")
            if set(loaded) == {"fusion"} and isinstance(loaded["fusion"], dict):
                loaded = loaded["fusion"]
            data.update(loaded)
        apply_overrides(data, [o[len("fusion."):] if o.startswith("fusion.") else o for o in overrides])
        return config_from_dict(cls, data)

    def lambda_rn_for(self, garment_type: str) -> float:
        if self.lambda_rn is not None:
            return float(self.lambda_rn)
        return LAMBDA_RN_DEFAULTS.get(garment_type, LAMBDA_RN_OTHER)


@dataclass
class FusionResult:
    """What :func:`fuse` returns.

    Attributes:
        vertices: (B, N, 3) float32 fused vertices, metres, normalised body frame; always finite.
        stages: (B, N, 3) vertices after each stage that ran: ``"init"`` (readout + interpolation),
            ``"edge_init"``, ``"normal"``.
        visible: (N,) bool vertices read from a pixel (the others were interpolated).
        diagnostics: per stage ``{"seconds", "steps", "first": {term: (B,) list}, "last": {...}}`` of the
            unweighted loss terms at the first and last step, plus ``"collision"`` (on/off and why).
        failed_frames: frame index -> what went wrong (non-finite loss, gradient or vertices); such a frame
            keeps its last finite vertices and stops being optimised; the others finish.
    """

    vertices: torch.Tensor
    stages: dict[str, torch.Tensor]
    visible: torch.Tensor
    diagnostics: dict
    failed_frames: dict[int, str] = field(default_factory=dict)

    @property
    def ok(self) -> bool:
        return not self.failed_frames


class Fuser:
    """Fusion for one garment template; holds everything that depends only on the template (renderer,
    edges, rest lengths, the initialisation plan), so calling it on many batches repeats none of it.

    Args:
        template_vertices: (N, 3) rest-pose vertices in the normalised body frame, metres.
        faces: (F, 3) triangles.
        raster: the template's :class:`TemplateRaster` (the same one the images were rendered with).
        garment_type: picks the default ``lambda_rn``.
        config: settings; None: the :data:`DEFAULT_PRESET`.
    """

    def __init__(
        self,
        template_vertices: torch.Tensor | np.ndarray,
        faces: torch.Tensor | np.ndarray,
        raster: TemplateRaster,
        garment_type: str = "custom",
        config: FusionConfig | None = None,
    ) -> None:
        self.config = config or FusionConfig.preset(DEFAULT_PRESET)
        self.config.validate()
        v = template_vertices
        v = v.detach().cpu() if torch.is_tensor(v) else torch.as_tensor(np.asarray(v))
        f = torch.as_tensor(np.asarray(faces) if not torch.is_tensor(faces) else faces).to(torch.int64)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise SkinfreeError(f"template vertices must be (N, 3), got {tuple(v.shape)}")
        if not bool(torch.isfinite(v).all()):
            raise SkinfreeError("template vertices are not finite")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0 or f.min() < 0 or f.max() >= len(v):
            raise SkinfreeError("template faces must be (F, 3) indices into the template vertices")
        if raster.num_vertices != len(v) or raster.faces.shape != f.shape or not torch.equal(raster.faces, f):
            raise SkinfreeError(
                f"the template raster was made for another garment ({raster.num_vertices} vertices, "
                f"{len(raster.faces)} faces; this template has {len(v)} and {len(f)})"
            )
        self.template = v.to(torch.float32)
        self.faces = f
        self.garment_type = garment_type
        self.raster = raster
        self.renderer = AttributeRenderer(raster)
        self.edges = mesh_edges(f)
        self.rest_lengths = L.edge_lengths(self.template[None], self.edges)[0]
        self.plan: InitPlan = make_init_plan(
            self.template, self.edges, raster, self.config.min_visible_weight, self.config.readout, self.config.lsq_mu
        )
        self.linear: LinearFusion | None = None
        if self.config.mode == "fast":
            c = self.config
            self.linear = LinearFusion(self.template, self.faces, self.edges, raster, c.smooth, c.smooth_order,
                                       c.normal_weight if c.use_normal else 0.0)

    # -- input checks ------------------------------------------------------------------------------
    def _check_images(self, images, what: str) -> torch.Tensor:
        want = (self.raster.num_views, 3, self.raster.height, self.raster.width)
        x = images.detach().cpu() if torch.is_tensor(images) else torch.as_tensor(np.asarray(images))
        if x.ndim == 4:
            x = x[None]
        if x.ndim != 5 or tuple(x.shape[1:]) != want:
            raise SkinfreeError(
                f"{what} images must be (B, {', '.join(map(str, want))}) for this garment's raster, "
                f"got {tuple(x.shape)}"
            )
        if not x.dtype.is_floating_point:
            raise SkinfreeError(f"{what} images must be decoded floats (metres / unit normals), got {x.dtype}")
        x = x.to(torch.float32)
        bad = ~torch.isfinite(x).flatten(1).all(1)
        if bool(bad.any()):
            raise SkinfreeError(
                f"{what} images hold NaN or inf in frame(s) {torch.nonzero(bad).squeeze(1).tolist()} "
                "(broken network output?)"
            )
        return x

    # -- the two stages ----------------------------------------------------------------------------
    def __call__(
        self,
        pos_images: torch.Tensor,
        nrm_images: torch.Tensor | None = None,
        body_vertices: torch.Tensor | np.ndarray | None = None,
        body_faces: torch.Tensor | np.ndarray | None = None,
    ) -> FusionResult:
        """Fuse a batch of frames (on the CPU; inputs on another device are copied over).

        Args:
            pos_images: (B, V, 3, H, W) decoded position images, metres.
            nrm_images: (B, V, 3, H, W) decoded normal images (unit; re-normalised here); needed for
                normal fusion.
            body_vertices: (B, Vb, 3) posed bodies (normalised frame, metres) for the collision loss.
            body_faces: (Fb, 3) body triangles.
        """
        cfg = self.config
        pos = self._check_images(pos_images, "position")
        B = pos.shape[0]
        nrm = None
        fast = cfg.mode == "fast"
        if cfg.use_normal and (cfg.normal_weight > 0 or cfg.refine_steps > 0 if fast else cfg.fusion_steps > 0):
            if nrm_images is None:
                raise SkinfreeError("normal fusion needs normal images (or switch it off: use_normal=False)")
            nrm = self._check_images(nrm_images, "normal")
            if nrm.shape[0] != B:
                raise SkinfreeError(f"{B} frames of position images but {nrm.shape[0]} of normal images")
        sdf = None
        diagnostics: dict = {"num_visible": self.plan.num_visible, "num_vertices": len(self.template)}
        if cfg.use_collision and (fast or (cfg.use_normal and cfg.fusion_steps > 0)):
            if body_vertices is None or body_faces is None:
                diagnostics["collision"] = "off (no posed body given)"
            else:
                bv = body_vertices
                bv = bv.detach().cpu() if torch.is_tensor(bv) else torch.as_tensor(np.asarray(bv))
                if bv.ndim != 3 or bv.shape[0] != B or bv.shape[2] != 3:
                    raise SkinfreeError(f"posed body vertices must be ({B}, Vb, 3), got {tuple(bv.shape)}")
                t0 = time.perf_counter()
                sdf = self._body_sdf(bv, body_faces, "normal" if fast else cfg.sdf_sign)
                diagnostics["sdf_build_seconds"] = time.perf_counter() - t0
                diagnostics["collision"] = "on"
        else:
            diagnostics["collision"] = "off (config)"

        if self.linear is not None:
            return self._fast(pos, nrm, sdf, diagnostics)
        failed: dict[int, str] = {}
        stages: dict[str, torch.Tensor] = {}
        t0 = time.perf_counter()
        with torch.no_grad():
            x = initial_positions(self.plan, self.template, pos, self.renderer)
        diagnostics["init"] = {"seconds": time.perf_counter() - t0}
        stages["init"] = x.clone()
        vis_w = self.plan.visible.to(torch.float32)

        if cfg.use_edge_init and cfg.init_steps > 0:
            target = x.detach().clone()

            def init_terms(v: torch.Tensor) -> dict[str, tuple[float, torch.Tensor]]:
                return {
                    "L_e": (1.0, L.edge_loss(v, self.edges, self.rest_lengths)),
                    "L_rv": (cfg.lambda_rv, L.displacement_loss(v, target, vis_w)),
                }

            x, diagnostics["edge_init"] = self._optimise("edge_init", x, cfg.init_steps, init_terms, failed)
            stages["edge_init"] = x.clone()

        if nrm is not None:
            x = self._normal_stage(x, nrm, sdf, cfg.fusion_steps, failed, diagnostics)
            stages["normal"] = x.clone()

        x = x.detach().to(torch.float32)
        bad = ~torch.isfinite(x).flatten(1).all(1)
        if bool(bad.any()):  # cannot happen (each step restores), but never hand out non-finite vertices
            for b in torch.nonzero(bad).squeeze(1).tolist():
                failed.setdefault(b, "non-finite vertices at the end")
                x[b] = stages["init"][b] if torch.isfinite(stages["init"][b]).all() else self.template
        return FusionResult(x, stages, self.plan.visible.clone(), diagnostics, failed)

    def _body_sdf(self, body_vertices: torch.Tensor, body_faces, sign_mode: str) -> BodySDF:
        """The posed bodies' SDF; refits the previous call's BVHs when the batch has the same shape (a
        clip's batches), which costs a fraction of a build."""
        old = getattr(self, "_sdf", None)
        bf = torch.as_tensor(np.asarray(body_faces) if not torch.is_tensor(body_faces) else body_faces)
        if (old is not None and old.sign_mode == sign_mode and old.num_frames == body_vertices.shape[0]
                and old.num_body_vertices == body_vertices.shape[1] and torch.equal(self._sdf_faces, bf)):
            old.update(body_vertices)
            old.stats = dict.fromkeys(old.stats, 0)
            return old
        self._sdf = BodySDF(body_vertices, bf, sign_mode=sign_mode)
        self._sdf_faces = bf
        return self._sdf

    def _normal_stage(self, x: torch.Tensor, nrm: torch.Tensor, sdf: BodySDF | None, steps: int,
                      failed: dict[int, str], diagnostics: dict, name: str = "normal") -> torch.Tensor:
        """Normal fusion: ``steps`` Adam steps of ``L_r + lambda_rn L_rn + lambda_e L_e + lambda_rv L_rv +
        lambda_c L_c`` from ``x`` (B, N, 3)."""
        cfg = self.config
        target1 = x.detach().clone()
        lam_rn = cfg.lambda_rn_for(self.garment_type)
        nrm_target = self.renderer.pixels(nrm).transpose(0, 1).contiguous()  # (P, B, 3) covered pixels
        nrm_target = nrm_target / nrm_target.norm(dim=-1, keepdim=True).clamp_min(1e-12)

        def normal_terms(v: torch.Tensor) -> dict[str, tuple[float, torch.Tensor]]:
            n = vertex_normals(v, self.faces)
            terms = {"L_r": (1.0, self._normal_render_loss(n, nrm_target))}
            if cfg.use_reg:
                terms["L_rn"] = (lam_rn, L.normal_consistency_loss(n, self.edges))
                terms["L_e"] = (cfg.lambda_e, L.edge_loss(v, self.edges, self.rest_lengths))
                terms["L_rv"] = (cfg.lambda_rv, L.displacement_loss(v, target1))
            if sdf is not None:
                terms["L_c"] = (cfg.lambda_c, L.collision_loss(sdf(v, outside_bound_ok=True)))
            return terms

        x, diagnostics[name] = self._optimise(name, x, steps, normal_terms, failed)
        if sdf is not None:
            diagnostics[name]["sdf_stats"] = dict(sdf.stats)
        return x

    def _fast(self, pos: torch.Tensor, nrm: torch.Tensor | None, sdf: BodySDF | None, diagnostics: dict) -> FusionResult:
        """Fast mode: linear solves (:mod:`skinfree.fusion.linear`)."""
        lin = self.linear
        stages: dict[str, torch.Tensor] = {}
        t0 = time.perf_counter()
        x = lin.positions(pos)
        stages["init"] = torch.from_numpy(x).to(torch.float32)
        diagnostics["init"] = {"seconds": time.perf_counter() - t0}
        if nrm is not None and lin.normal_weight > 0:
            t0 = time.perf_counter()
            x = lin.with_normals(x, pos, nrm)
            stages["linear_normal"] = torch.from_numpy(x).to(torch.float32)
            diagnostics["linear_normal"] = {"seconds": time.perf_counter() - t0, "edges": len(lin.normal_edges)}
        failed: dict[int, str] = {}
        if nrm is not None and self.config.refine_steps > 0:
            xt = self._normal_stage(torch.from_numpy(x).to(torch.float32), nrm, sdf, self.config.refine_steps,
                                    failed, diagnostics)
            stages["normal"] = xt.clone()
            x = xt.double().numpy()
        if sdf is not None:
            t0 = time.perf_counter()
            x, moved = lin.project_out(x, sdf, self.config.contact_eps)
            stages["collision"] = torch.from_numpy(x).to(torch.float32)
            diagnostics["collision_projection"] = {"seconds": time.perf_counter() - t0,
                                                   "moved_pct": 100.0 * float(moved.mean())}
        out = torch.from_numpy(x).to(torch.float32)
        bad = ~torch.isfinite(out).flatten(1).all(1)
        for b in torch.nonzero(bad).squeeze(1).tolist():  # a singular solve; never hand out NaN
            failed[b] = "non-finite vertices from the linear solve"
            out[b] = self.template
        return FusionResult(out, stages, self.plan.visible.clone(), diagnostics, failed)

    def _normal_render_loss(self, normals: torch.Tensor, target: torch.Tensor) -> torch.Tensor:
        """L_r on the covered pixels only (the silhouette): ``mean_p |nhat_p - n_p|_1``, (B,).

        Args:
            normals: (B, N, 3) vertex normals.
            target: (P, B, 3) target normals at the covered pixels.
        """
        rend = self.renderer.render_pixels(normals).transpose(0, 1)  # (P, B, 3), contiguous
        return L.normal_pixel_loss(rend, target)

    def _optimise(
        self,
        name: str,
        x0: torch.Tensor,
        steps: int,
        terms_fn: Callable[[torch.Tensor], dict[str, tuple[float, torch.Tensor]]],
        failed: dict[int, str],
    ) -> tuple[torch.Tensor, dict]:
        """Adam over ``steps``; a frame whose loss, gradient or vertices go non-finite is frozen at its last
        finite vertices and recorded in ``failed``."""
        B = x0.shape[0]
        good = x0.detach().clone()
        active = torch.tensor([b not in failed for b in range(B)])
        x = good.clone().requires_grad_(True)
        opt = torch.optim.Adam([x], lr=self.config.lr)
        sched = None
        if self.config.lr_schedule == "cosine" and steps > 1:
            sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, steps, eta_min=0.01 * self.config.lr)
        first: dict[str, list] = {}
        last: dict[str, list] = {}
        t0 = time.perf_counter()
        for step in range(steps):
            opt.zero_grad(set_to_none=False)
            terms = terms_fn(x)
            total = sum(w * v for w, v in terms.values())  # (B,)
            if step == 0:
                first = {k: v.detach().tolist() for k, (_, v) in terms.items()}
            last = {k: v.detach().tolist() for k, (_, v) in terms.items()}
            self._fail(~torch.isfinite(total.detach()) & active, active, failed, f"{name} step {step}: non-finite loss")
            if not bool(active.any()):
                break
            total[active].sum().backward()
            self._fail(~torch.isfinite(x.grad).flatten(1).all(1) & active, active, failed,
                       f"{name} step {step}: non-finite gradient")
            with torch.no_grad():
                x.grad[~active] = 0
                x.grad.nan_to_num_(0.0, 0.0, 0.0)
            opt.step()
            if sched is not None:
                sched.step()
            with torch.no_grad():
                self._fail(~torch.isfinite(x).flatten(1).all(1) & active, active, failed,
                           f"{name} step {step}: non-finite vertices")
                x[~active] = good[~active]
                good[active] = x[active]
        return good, {"seconds": time.perf_counter() - t0, "steps": steps, "first": first, "last": last}

    @staticmethod
    def _fail(bad: torch.Tensor, active: torch.Tensor, failed: dict[int, str], why: str) -> None:
        for b in torch.nonzero(bad).squeeze(1).tolist():
            failed[b] = why
            active[b] = False


def fuse(
    template_vertices: torch.Tensor | np.ndarray,
    faces: torch.Tensor | np.ndarray,
    raster: TemplateRaster,
    pos_images: torch.Tensor,
    nrm_images: torch.Tensor | None,
    body_vertices: torch.Tensor | np.ndarray | None = None,
    body_faces: torch.Tensor | np.ndarray | None = None,
    config: FusionConfig | None = None,
    garment_type: str = "custom",
) -> FusionResult:
    """Fuse transferred images into garment vertices (one call; see :class:`Fuser` to reuse the set-up).

    Args:
        template_vertices: (N, 3) template, normalised body frame, metres.
        faces: (F, 3) template triangles.
        raster: the template raster the images were rendered with.
        pos_images: (B, V, 3, H, W) decoded position images, metres.
        nrm_images: (B, V, 3, H, W) decoded unit normal images (None only with ``use_normal=False``).
        body_vertices: (B, Vb, 3) posed bodies for the collision loss (None: no collision term).
        body_faces: (Fb, 3).
        config: :class:`FusionConfig` (None: the :data:`DEFAULT_PRESET`).
        garment_type: "tshirt", "pants", ... (sets the default lambda_rn).

    Returns:
        :class:`FusionResult` with (B, N, 3) vertices.
    """
    fuser = Fuser(template_vertices, faces, raster, garment_type, config)
    return fuser(pos_images, nrm_images, body_vertices, body_faces)
