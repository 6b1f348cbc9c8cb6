"""Does the cloth solver add energy? A kicked sheet hanging from its top edge, with no body and no contact.

    .venv/bin/python experiments/sim_energy.py [--kick 0.3] [--seconds 5] [--iterations 5] [--substeps 10] \
        [--air-damping 0] [--grid 20] [--bending 1] [--membrane 1] [--area 1] [--membrane-damping S]

A 0.5 x 0.5 m sheet of the skirt's fabric (woven cotton, the built-in values) hangs from its pinned top row in
newton's VBD solver, with the dataset's time step. Every free vertex is given ``--kick`` m/s across the sheet at
the start. Printed every 0.5 s: the kinetic energy and the kinetic plus gravitational energy above the start, in
mJ. Physical cloth can only lose that energy (its elastic energy is not counted, and is >= 0); the last lines
give its ratio against the kick: the peak over every frame, the mean over the second half, and at the end
(``energy gain: X``). The sheet starts at its rest shape, so a ratio above 1 at any time means the solver fed it
motion, as it fed the skirt's sway on a still body (``sim_still.py``). The energy swings by a factor of
several within a second, so the peak and the mean say more than one sample.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np


def sheet(n: int, size: float) -> tuple[np.ndarray, np.ndarray]:
    """(n*n, 3) vertices of a vertical sheet hanging down from z = 1 m, and its (2(n-1)^2, 3) triangles."""
    xs = np.linspace(-size / 2, size / 2, n)
    zs = np.linspace(1.0, 1.0 - size, n)
    v = np.array([[x, 0.0, z] for z in zs for x in xs])
    i, j = np.meshgrid(np.arange(n - 1), np.arange(n - 1), indexing="ij")
    a = (i * n + j).ravel()
    f = np.concatenate([np.stack([a, a + n, a + 1], 1), np.stack([a + 1, a + n, a + n + 1], 1)])
    return v, f


def check(grid: int = 20, substeps: int = 1, iterations: int = 1, seconds: float = 1.0, kick: float = 0.3,
          air_damping: float = 0.0, bending: float = 1.0, membrane: float = 1.0, area: float = 1.0,
          membrane_damping: float | None = None) -> None:
    """Raises ValueError naming the settings a run cannot take."""
    if grid < 3 or substeps < 1 or iterations < 1 or seconds <= 0 or air_damping < 0 or kick <= 0 \
            or bending < 0 or membrane <= 0 or area < 0 or (membrane_damping is not None and membrane_damping < 0):
        raise ValueError("need --grid >= 3, --substeps and --iterations >= 1, --seconds > 0, --kick > 0, "
                         "--membrane > 0, --air-damping, --bending, --area and --membrane-damping >= 0")


def energy_run(kick: float = 0.3, seconds: float = 5.0, iterations: int | None = None, substeps: int | None = None,
               air_damping: float = 0.0, grid: int = 20, bending: float = 1.0, membrane: float = 1.0,
               area: float = 1.0, membrane_damping: float | None = None, on_frame=None) -> dict:
    """Simulate the kicked sheet. Returns ``trace`` (per frame: kinetic plus gravitational energy above the start,
    over the kick's), ``kinetic_mj`` (per frame), ``kick_mj``, ``peak``, ``peak_s`` (its time), ``late_mean`` (the
    mean of ``trace`` over the second half), ``gain`` (the last frame's), ``fabric``, ``membrane_damping`` (newton's
    tri_kd used) and ``seconds_taken``. ``on_frame(t, kinetic_mj, energy_mj)`` is called every frame.

    Raises:
        ValueError: a setting out of range (see :func:`check`).
    """
    from skinfree.sim.cloth import SimConfig

    dflt = SimConfig()
    iterations = dflt.iterations if iterations is None else iterations
    substeps = dflt.substeps if substeps is None else substeps
    check(grid, substeps, iterations, seconds, kick, air_damping, bending, membrane, area, membrane_damping)

    import newton
    import warp as wp

    from skinfree.garments.template import GarmentTemplate
    from skinfree.sim.cloth import material
    from skinfree.sim.fabric import get_fabric

    wp.config.quiet = True
    size, fps = 0.5, 30.0
    v, f = sheet(grid, size)
    cfg = SimConfig(tri_kd=membrane_damping)
    mat = material(GarmentTemplate("sheet", "skirt", v.astype(np.float32), f, fabric="woven_cotton"), cfg)
    # bending from the grid spacing, not material()'s mean edge (diagonals in), as the recorded figures were measured
    edge_ke = bending * get_fabric(mat["fabric"]).edge_ke(size / (grid - 1))
    kd = mat["tri_kd"]
    b = newton.ModelBuilder()
    b.add_cloth_mesh(pos=wp.vec3(0.0, 0.0, 0.0), rot=wp.quat_identity(), scale=1.0, vel=wp.vec3(0.0, 0.0, 0.0),
                     vertices=[wp.vec3(*p) for p in v.tolist()], indices=f.reshape(-1).tolist(),
                     density=mat["density"], tri_ke=membrane * mat["tri_ke"],
                     tri_ka=membrane * area * mat["tri_ka"], tri_kd=kd,
                     edge_ke=edge_ke, edge_kd=cfg.edge_kd, particle_radius=cfg.particle_radius)
    b.color(include_bending=True)
    model = b.finalize(device="cpu")
    pins = np.arange(grid)
    flags = model.particle_flags.numpy()
    flags[pins] &= ~int(newton.ParticleFlags.ACTIVE)
    model.particle_flags = wp.array(flags, device="cpu")
    solver = newton.solvers.SolverVBD(model, iterations=iterations)
    s0, s1 = model.state(), model.state()
    control = model.control()
    qd = np.zeros_like(v, dtype=np.float32)
    qd[grid:, 1] = kick
    s0.particle_qd.assign(qd)
    mass = model.particle_mass.numpy().astype(np.float64)
    g = float(np.linalg.norm(model.gravity.numpy().reshape(-1, 3)[-1]))
    dt = 1.0 / fps / substeps
    decay = float(np.exp(-air_damping * dt))

    def energy(state) -> tuple[float, float]:
        q = state.particle_q.numpy().astype(np.float64)
        ke = 0.5 * float((mass[:, None] * state.particle_qd.numpy().astype(np.float64) ** 2).sum())
        return ke, ke + g * float((mass * q[:, 2]).sum())

    ke0, e0 = energy(s0)
    pe0 = e0 - ke0
    t0 = time.perf_counter()
    trace, kinetic = [], []
    for fi in range(1, int(round(seconds * fps)) + 1):
        for _ in range(substeps):
            if decay < 1:
                s0.particle_qd.assign(s0.particle_qd.numpy() * decay)
            s0.clear_forces()
            solver.step(s0, s1, control, None, dt)
            s0, s1 = s1, s0
        ke, e = energy(s0)
        trace.append((e - pe0) / ke0)
        kinetic.append(1000 * ke)
        if on_frame is not None:
            on_frame(fi / fps, 1000 * ke, 1000 * (e - pe0))
    peak = int(np.argmax(trace))
    return {"trace": trace, "kinetic_mj": kinetic, "kick_mj": 1000 * ke0, "peak": trace[peak],
            "peak_s": (peak + 1) / fps, "late_mean": float(np.mean(trace[len(trace) // 2:])), "gain": trace[-1],
            "fabric": mat["fabric"], "membrane_damping": kd, "seconds_taken": time.perf_counter() - t0}


def main() -> int:
    from skinfree.sim.cloth import SimConfig

    dflt = SimConfig()
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--kick", type=float, default=0.3, help="m/s given to every free vertex at the start")
    ap.add_argument("--seconds", type=float, default=5.0)
    ap.add_argument("--iterations", type=int, default=dflt.iterations)
    ap.add_argument("--substeps", type=int, default=dflt.substeps)
    ap.add_argument("--air-damping", type=float, default=0.0, help="1/s, as SimConfig.air_damping")
    ap.add_argument("--grid", type=int, default=20, help="vertices per side")
    ap.add_argument("--bending", type=float, default=1.0, help="a factor on the fabric's bending stiffness")
    ap.add_argument("--membrane", type=float, default=1.0,
                    help="a factor on the fabric's membrane stiffness (newton tri_ke and tri_ka)")
    ap.add_argument("--area", type=float, default=1.0, help="a further factor on its area stiffness (tri_ka)")
    ap.add_argument("--membrane-damping", type=float, default=None, help="newton tri_kd, s (default: the fabric's)")
    ap.add_argument("--threads", type=int, default=1)
    a = ap.parse_args()
    opts = dict(kick=a.kick, seconds=a.seconds, iterations=a.iterations, substeps=a.substeps,
                air_damping=a.air_damping, grid=a.grid, bending=a.bending, membrane=a.membrane, area=a.area,
                membrane_damping=a.membrane_damping)
    try:
        check(**opts)
    except ValueError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2

    from skinfree.threads import set_threads

    set_threads(a.threads)
    fps = 30.0
    print(f"sheet {a.grid}x{a.grid}, kick {a.kick} m/s, {a.iterations} iterations, {a.substeps} substeps, air damping "
          f"{a.air_damping:g}/s, bending x{a.bending:g}, membrane x{a.membrane:g} (area x{a.area:g})")

    def show(t: float, ke: float, e: float) -> None:
        if round(t * fps) % int(fps / 2) == 0:
            print(f"  t {t:.1f} s: kinetic {ke:.2f} mJ, kinetic + gravity {e:.2f} mJ", flush=True)

    r = energy_run(**opts, on_frame=show)
    print(f"{r['fabric']}, membrane damping {r['membrane_damping']:g} s, kick {r['kick_mj']:.2f} mJ; "
          f"{r['seconds_taken']:.0f} s")
    print(f"peak: {r['peak']:.2f} at t {r['peak_s']:.2f} s; mean over the second half: {r['late_mean']:.2f}")
    print(f"energy gain: {r['gain']:.2f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
