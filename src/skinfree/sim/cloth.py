"""Cloth simulation of a garment on a moving, deforming body with newton's VBD solver.

The body is one static mesh shape whose points and velocities are rewritten every substep (linear
interpolation between frames) and refit; pinned garment vertices (waistband, collar) follow their body
vertex with the rigid motion that best fits the body surface around it. The garment first settles at the first body frame, then follows the motion.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass
from typing import Callable

import numpy as np

from skinfree.errors import SimulationFailed
from skinfree.garments.template import GarmentTemplate
from skinfree.sim.fabric import GARMENT_FABRIC, get_fabric, mean_edge_length
from skinfree.sim.quality import BodySDF, frame_quality


@dataclass
class SimConfig:
    """Cloth and contact settings (SI units). Defaults were stable on every garment we ship.

    The material fields left at None come from the template's fabric (:mod:`skinfree.sim.fabric`);
    a number overrides it for every garment.
    """

    substeps: int = 10
    iterations: int = 5
    settle_frames: int = 20
    fabric: str | None = None  # None: the template's fabric, else its garment type's
    density: float | None = None
    tri_ke: float | None = None
    tri_ka: float | None = None
    tri_kd: float | None = None
    edge_ke: float | None = None
    edge_kd: float = 1e-6
    particle_radius: float = 0.004
    # the cloth's velocity relative to the body's carried frame decays at this rate, 1/s (air drag); 0: none
    air_damping: float = 0.0
    contact_ke: float = 1e4
    contact_kd: float = 1e-2
    contact_mu: float | None = None
    contact_gap: float = 0.01
    # None: on for loose garments (legs otherwise pass between skirt vertices), off for tight ones
    full_surface_contact: bool | None = None
    # simulate in a frame that travels with the body's horizontal root translation, with its acceleration
    # as a fictitious force: a body walking at 1.2 m/s otherwise walked through the front of a loose shirt
    carry_horizontal: bool = True
    # hands collide with the cloth: off by default, fingers passing through a skirt caught and tore it
    collide_hands: bool = False
    device: str | None = None  # None: CUDA when available, else CPU
    # failure detection
    max_stretch: float = 3.0
    # frames in a row the stretch may stay above max_stretch: a knee lifted through a skirt pinches a few
    # edges to 3.4x for 2 frames and lets go, an explosion does not; twice max_stretch fails at once
    stretch_patience: int = 3
    max_speed: float = 25.0  # m/s of any vertex between frames

    def to_dict(self) -> dict:
        return asdict(self)


@dataclass
class SimResult:
    """A simulated clip: garment vertices (T, N, 3) float32 in metres and per-frame quality (each (T,))."""

    vertices: np.ndarray
    quality: dict[str, np.ndarray]
    seconds: float


def material(template: GarmentTemplate, cfg: SimConfig) -> dict[str, float]:
    """newton material settings for ``template``: its fabric's values unless ``cfg`` overrides them."""
    fab = get_fabric(cfg.fabric or template.fabric or GARMENT_FABRIC.get(template.garment_type, "cotton_jersey"))
    edge = mean_edge_length(template.sewn_vertices, template.faces)
    pick = lambda v, d: float(d if v is None else v)  # noqa: E731
    return {
        "fabric": fab.name,
        "density": pick(cfg.density, fab.density),
        "tri_ke": pick(cfg.tri_ke, fab.mu),
        "tri_ka": pick(cfg.tri_ka, fab.lam),
        "tri_kd": pick(cfg.tri_kd, fab.damping),
        "edge_ke": pick(cfg.edge_ke, fab.edge_ke(edge)),
        "contact_mu": pick(cfg.contact_mu, fab.friction),
    }


def _device(cfg: SimConfig) -> str:
    import warp as wp

    if cfg.device:
        return cfg.device
    return "cuda:0" if wp.get_cuda_device_count() > 0 else "cpu"


def simulate(
    template: GarmentTemplate,
    body_vertices: np.ndarray,
    body_faces: np.ndarray,
    fps: float,
    config: SimConfig | None = None,
    on_frame: Callable[[int], None] | None = None,
    name: str = "clip",
    root_translation: np.ndarray | None = None,
    collision_faces: np.ndarray | None = None,
) -> SimResult:
    """Simulate ``template`` on a body moving through ``body_vertices``.

    Args:
        template: garment at the rest pose of the body's first frame.
        body_vertices: (T, V, 3) float posed body, metres, world frame; frame 0 should match the template's
            rest body (motions start at the rest pose).
        body_faces: (F, 3) body triangles.
        fps: frame rate of ``body_vertices``.
        config: solver settings.
        on_frame: called with the frame index after each recorded frame (progress bars).
        name: used in error messages.
        root_translation: (T, 3) the body's root translation, metres; with ``config.carry_horizontal`` its
            horizontal part moves the simulation frame (collisions see only the motion relative to the root).
        collision_faces: (F', 3) the body triangles the cloth collides with (default ``body_faces``); the
            quality figures always use the whole closed body.

    Returns:
        :class:`SimResult` with (T, N, 3) vertices.

    Raises:
        SimulationFailed: the garment exploded (stretch/speed limits) or went non-finite.
    """
    import warp as wp

    wp.config.quiet = True
    cfg = config or SimConfig()
    t0 = time.perf_counter()
    body_faces = np.asarray(body_faces, np.int32)
    body_vertices, carry = _carried(np.asarray(body_vertices, np.float32), root_translation, cfg, name)
    carrying = cfg.carry_horizontal and root_translation is not None
    n_frames = body_vertices.shape[0]
    coll_faces = body_faces if collision_faces is None else np.asarray(collision_faces, np.int32)
    cloth = _Cloth(template, body_vertices[0], coll_faces, cfg, _device(cfg))
    carry_vel = np.zeros_like(carry)
    carry_vel[1:] = (carry[1:] - carry[:-1]) * fps
    frame_dt = 1.0 / fps
    if not cfg.air_damping >= 0:
        raise SimulationFailed(f"{name}: air_damping must be >= 0 per second, got {cfg.air_damping}")
    decay = float(np.exp(-cfg.air_damping * (frame_dt / cfg.substeps)))  # of the velocity, per substep
    check = _FrameCheck(template, body_vertices[0], body_faces, cfg, name)
    out = np.zeros((n_frames, template.num_vertices, 3), np.float32)
    quality = {k: np.zeros(n_frames) for k in ("inside_fraction", "max_depth_m", "max_stretch")}
    prev = template.vertices.copy()
    # frames: settle_frames copies of frame 0, then the motion
    schedule = [0] * cfg.settle_frames + list(range(n_frames))
    prev_body = body_vertices[0]
    prev_fi = 0
    for step, fi in enumerate(schedule):
        cur_body = body_vertices[fi]
        if carrying:
            # the frame's change of velocity over this step, felt by the cloth as a fictitious force
            cloth.set_frame_acceleration((carry_vel[fi] - carry_vel[prev_fi]) * fps)
        prev_fi = fi
        cloth.advance(prev_body, cur_body, frame_dt, decay)
        prev_body = cur_body
        cur = cloth.positions()
        if not np.isfinite(cur).all():
            raise SimulationFailed(f"{name}: garment went non-finite at frame {fi} (step {step})")
        speed = float(np.linalg.norm(cur - prev, axis=1).max() / frame_dt)
        prev = cur
        if step < cfg.settle_frames:
            continue
        q = check(cur, cur_body, speed, fi)
        out[fi] = cur + carry[fi]
        for k, v in q.items():
            quality[k][fi] = v
        if on_frame is not None:
            on_frame(fi)
    return SimResult(out, quality, time.perf_counter() - t0)


def _carried(body_vertices: np.ndarray, root_translation: np.ndarray | None, cfg: SimConfig,
             name: str) -> tuple[np.ndarray, np.ndarray]:
    """The body (T, V, 3) in the frame that travels with its horizontal root translation (``carry_horizontal``),
    and (T, 3) that frame's offset from the world, metres (zero when nothing is carried)."""
    n_frames = body_vertices.shape[0]
    carry = np.zeros((n_frames, 3), np.float32)
    if cfg.carry_horizontal and root_translation is not None:
        rt = np.asarray(root_translation, np.float32)
        if rt.shape != (n_frames, 3):
            raise SimulationFailed(f"{name}: root_translation must be ({n_frames}, 3), got {rt.shape}")
        carry[:, :2] = rt[:, :2] - rt[0, :2]
        body_vertices = body_vertices - carry[:, None]
    return body_vertices, carry


class _Cloth:
    """newton's model of one garment on one body mesh, its collision pipeline and VBD solver, stepped frame by
    frame with the body's points rewritten every substep."""

    def __init__(self, template: GarmentTemplate, rest_body: np.ndarray, collision_faces: np.ndarray,
                 cfg: SimConfig, device: str) -> None:
        import newton
        import warp as wp

        full_surface = template.loose if cfg.full_surface_contact is None else cfg.full_surface_contact
        mat = material(template, cfg)
        builder = newton.ModelBuilder()
        # rest lengths and angles come from the sewn shape; the cloth starts from the draped one
        builder.add_cloth_mesh(
            pos=wp.vec3(0.0, 0.0, 0.0),
            rot=wp.quat_identity(),
            scale=1.0,
            vel=wp.vec3(0.0, 0.0, 0.0),
            vertices=[wp.vec3(*p) for p in template.sewn_vertices.tolist()],
            indices=template.faces.reshape(-1).tolist(),
            density=mat["density"],
            tri_ke=mat["tri_ke"],
            tri_ka=mat["tri_ka"],
            tri_kd=mat["tri_kd"],
            edge_ke=mat["edge_ke"],
            edge_kd=cfg.edge_kd,
            particle_radius=cfg.particle_radius,
        )
        body_mesh = newton.Mesh(rest_body, collision_faces.reshape(-1), compute_inertia=False, is_solid=False)
        builder.add_shape_mesh(body=-1, mesh=body_mesh, cfg=newton.ModelBuilder.ShapeConfig(mu=mat["contact_mu"]))
        builder.color(include_bending=True)
        model = builder.finalize(device=device)
        model.soft_contact_ke = cfg.contact_ke
        model.soft_contact_kd = cfg.contact_kd
        model.soft_contact_mu = mat["contact_mu"]
        self.gravity0 = np.asarray(model.gravity.numpy(), np.float64).reshape(-1, 3)[-1].copy()
        self.pins = template.pins
        if len(self.pins):
            flags = model.particle_flags.numpy()
            flags[self.pins] = flags[self.pins] & ~int(newton.ParticleFlags.ACTIVE)
            model.particle_flags = wp.array(flags, device=device)
        self.pipeline = newton.CollisionPipeline(
            model, soft_contact_gap=cfg.contact_gap, enable_rigid_soft_full_surface_contact=full_surface
        )
        self.contacts = self.pipeline.contacts()
        self.solver = newton.solvers.SolverVBD(model, iterations=cfg.iterations)
        self.state0, self.state1 = model.state(), model.state()
        if template.rest_shape is not None:
            for st in (self.state0, self.state1):
                st.particle_q.assign(template.vertices)
        self.control = model.control()
        self.model, self.wmesh, self.substeps = model, body_mesh.mesh, cfg.substeps
        self.pin_rig = _PinRig(rest_body, template.pin_body_vertices, template.vertices[self.pins]) \
            if len(self.pins) else None

    def set_frame_acceleration(self, accel: np.ndarray) -> None:
        """Gravity less the simulation frame's acceleration ``accel`` (3,), m/s^2."""
        self.model.set_gravity(tuple((self.gravity0 - accel).tolist()))

    def advance(self, prev_body: np.ndarray, cur_body: np.ndarray, frame_dt: float, decay: float) -> None:
        """One frame of substeps with the body moving linearly from ``prev_body`` to ``cur_body`` (V, 3), the
        cloth's velocity scaled by ``decay`` each substep (air damping) and the pins on their targets."""
        sub_dt = frame_dt / self.substeps
        body_vel = (cur_body - prev_body) / frame_dt
        for s in range(self.substeps):
            a = (s + 1) / self.substeps
            pts = (1 - a) * prev_body + a * cur_body
            self.wmesh.points.assign(pts)
            self.wmesh.velocities.assign(body_vel)
            self.wmesh.refit()
            st = self.state0
            if self.pin_rig is not None or decay < 1:
                q = st.particle_q.numpy()
                qd = st.particle_qd.numpy() * decay
                if self.pin_rig is not None:
                    target = self.pin_rig.targets(pts)
                    qd[self.pins] = (target - q[self.pins]) / sub_dt
                    q[self.pins] = target
                    st.particle_q.assign(q)
                st.particle_qd.assign(qd)
            st.clear_forces()
            self.pipeline.collide(st, self.contacts)
            self.solver.step(st, self.state1, self.control, self.contacts, sub_dt)
            self.state0, self.state1 = self.state1, self.state0

    def positions(self) -> np.ndarray:
        """(N, 3) the cloth's vertices now, a copy (a view would alias earlier frames after the state swaps)."""
        return self.state0.particle_q.numpy().copy()


class _FrameCheck:
    """Per-frame quality of the simulated garment against the whole closed body, and the failure rules: a
    stretch above ``max_stretch`` for ``stretch_patience`` frames in a row, twice it once, or a vertex faster
    than ``max_speed``."""

    def __init__(self, template: GarmentTemplate, rest_body: np.ndarray, body_faces: np.ndarray, cfg: SimConfig,
                 name: str) -> None:
        self.edges = template.edges()
        sewn = template.sewn_vertices
        self.rest_len = np.linalg.norm(sewn[self.edges[:, 0]] - sewn[self.edges[:, 1]], axis=1)
        self.sdf = BodySDF(rest_body[None], body_faces, sign_mode="winding")
        self.cfg, self.name = cfg, name
        self.over = 0  # frames in a row above max_stretch

    def __call__(self, garment: np.ndarray, body: np.ndarray, speed: float, fi: int) -> dict[str, float]:
        """:func:`frame_quality` of ``garment`` (N, 3) on ``body`` (V, 3) at frame ``fi``, its fastest vertex
        moving at ``speed`` m/s; raises :class:`SimulationFailed` where the garment exploded."""
        cfg = self.cfg
        self.sdf.update(body[None])
        q = frame_quality(garment, self.sdf, self.edges, self.rest_len)
        self.over = self.over + 1 if q["max_stretch"] > cfg.max_stretch else 0
        if self.over >= max(1, cfg.stretch_patience) or q["max_stretch"] > 2 * cfg.max_stretch \
                or speed > cfg.max_speed:
            raise SimulationFailed(
                f"{self.name}: garment exploded at frame {fi} (max stretch {q['max_stretch']:.2f}, "
                f"max speed {speed:.1f} m/s)"
            )
        return q


class _PinRig:
    """Targets of pinned garment vertices: each rides the rigid motion that best fits the body surface
    around its body vertex (weighted Kabsch over a few centimetres).

    A pin tied to a single body vertex, or to one body triangle's frame, stretched the waistband: neighbouring
    pins sat on skin that slides and turns differently (2x edge stretch at the back of a skirt within 0.5 s of
    walking). Neighbouring pins share most of their patch, so the band moves almost rigidly, as an elastic
    waistband does.
    """

    def __init__(self, rest_body: np.ndarray, pin_body_vertices: np.ndarray, pin_rest: np.ndarray,
                 radius: float = 0.05, min_neighbours: int = 12):
        from scipy.spatial import cKDTree

        rest_body = np.asarray(rest_body, np.float64)
        tree = cKDTree(rest_body)
        centres = rest_body[np.asarray(pin_body_vertices)]
        near = tree.query_ball_point(centres, radius)
        kmax = max(min_neighbours, max(len(n) for n in near))
        idx = np.zeros((len(centres), kmax), np.int64)
        w = np.zeros((len(centres), kmax))
        for p, n in enumerate(near):
            if len(n) < min_neighbours:
                n = tree.query(centres[p], min_neighbours)[1].tolist()
            d = np.linalg.norm(rest_body[n] - centres[p], axis=1)
            idx[p, : len(n)] = n
            w[p, : len(n)] = np.exp(-0.5 * (d / (0.5 * radius)) ** 2)
        self.idx, self.w = idx, w / w.sum(1, keepdims=True)
        self.c0 = np.einsum("pk,pkc->pc", self.w, rest_body[idx])
        self.x0 = rest_body[idx] - self.c0[:, None]
        self.local = np.asarray(pin_rest, np.float64) - self.c0

    def targets(self, body: np.ndarray) -> np.ndarray:
        """(P, 3) pin positions for body vertices ``body`` (V, 3)."""
        x = np.asarray(body, np.float64)[self.idx]
        c = np.einsum("pk,pkc->pc", self.w, x)
        h = np.einsum("pk,pki,pkj->pij", self.w, self.x0, x - c[:, None])
        u, _, vt = np.linalg.svd(h)
        d = np.sign(np.linalg.det(np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)))
        vt[:, 2] *= d[:, None]
        rot = np.swapaxes(vt, 1, 2) @ np.swapaxes(u, 1, 2)
        return (c + np.einsum("pij,pj->pi", rot, self.local)).astype(np.float32)


def drape(
    template: GarmentTemplate,
    rest_body: np.ndarray,
    body_faces: np.ndarray,
    *,
    seconds: float = 1.5,
    fps: float = 30.0,
    config: SimConfig | None = None,
) -> GarmentTemplate:
    """Let ``template`` settle under gravity on the motionless rest body; the result keeps ``template``'s
    shape as its sewn rest state (:attr:`GarmentTemplate.rest_shape`) and the draped positions as vertices.

    Args:
        template: the garment as sewn (its vertices are the cloth's rest lengths).
        rest_body: (V, 3) body at the template's rest pose, metres.
        body_faces: (F, 3) body triangles.
        seconds: simulated settling time.
    """
    from dataclasses import replace

    cfg = replace(config or SimConfig(), settle_frames=0)
    frames = max(2, int(round(seconds * fps)))
    body = np.repeat(np.asarray(rest_body, np.float32)[None], frames, 0)
    res = simulate(template, body, body_faces, fps, cfg, name=f"drape of {template.name}")
    return replace(template, vertices=res.vertices[-1], rest_shape=template.sewn_vertices.copy())
