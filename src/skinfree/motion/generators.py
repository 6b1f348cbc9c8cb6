"""Procedural motions for anny's ``local-ref`` parameterisation, with seeded variation.

Every generator starts at the rest pose (A-pose) and ramps its motion in over ``ramp_s`` seconds, so a cloth
simulation can settle at rest first. Signs measured on anny: hip flexion ``upperleg01.*`` about -x, knee
flexion ``lowerleg01.*`` about +x, left arm raise ``upperarm01.L`` about -y (right +y), arm swing forward
about -x, torso twist ``spine0*`` about z.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Callable

import numpy as np

from skinfree.errors import SkinfreeError
from skinfree.motion.clip import MotionClip

X, Y, Z = np.eye(3, dtype=np.float64)


@dataclass
class Variation:
    """Seeded variation of one clip: cycle speed, amplitude and phase multipliers/offsets."""

    speed: float = 1.0
    amplitude: float = 1.0
    phase: float = 0.0

    @classmethod
    def sample(cls, rng: np.random.Generator, strength: float = 1.0) -> "Variation":
        return cls(
            speed=float(np.exp(rng.uniform(-0.2, 0.2) * strength)),
            amplitude=float(np.exp(rng.uniform(-0.25, 0.15) * strength)),
            phase=float(rng.uniform(0, 2 * np.pi) * strength),
        )


class _Pose:
    """Accumulates per-bone axis-angle curves (T, 3)."""

    def __init__(self, bones: list[str], t: int) -> None:
        self.index = {b: i for i, b in enumerate(bones)}
        self.poses = np.zeros((t, len(bones), 3))
        self.trans = np.zeros((t, 3))

    def rot(self, bone: str, axis: np.ndarray, angle: np.ndarray) -> None:
        self.poses[:, self.index[bone]] += np.asarray(angle)[:, None] * axis[None]


def _ramp(t: np.ndarray, ramp_s: float) -> np.ndarray:
    """0 at t=0 rising smoothly to 1 at ramp_s (smoothstep)."""
    x = np.clip(t / max(ramp_s, 1e-6), 0.0, 1.0)
    return x * x * (3 - 2 * x)


def _both_legs(p: _Pose, hip_l, hip_r, knee_l, knee_r) -> None:
    p.rot("upperleg01.L", -X, hip_l)
    p.rot("upperleg01.R", -X, hip_r)
    p.rot("lowerleg01.L", X, knee_l)
    p.rot("lowerleg01.R", X, knee_r)


def _walk(p: _Pose, t, v: Variation, w: np.ndarray, run: bool = False) -> None:
    f = (1.4 if run else 0.9) * v.speed
    ph = 2 * np.pi * f * t + v.phase
    a = v.amplitude * w
    hip, knee, arm = (0.55, 1.1, 0.6) if run else (0.35, 0.55, 0.3)
    _both_legs(
        p,
        a * hip * np.sin(ph),
        -a * hip * np.sin(ph),
        a * knee * np.clip(np.sin(ph + 1.2), 0, None),
        a * knee * np.clip(np.sin(ph + 1.2 + np.pi), 0, None),
    )
    p.rot("upperarm01.L", -X, -a * arm * np.sin(ph))
    p.rot("upperarm01.R", -X, a * arm * np.sin(ph))
    if run:
        p.rot("lowerarm01.L", -X, a * 0.9)
        p.rot("lowerarm01.R", -X, a * 0.9)
    p.rot("spine03", Z, a * 0.08 * np.sin(ph))
    p.trans[:, 2] += a * (0.03 if run else 0.012) * np.abs(np.sin(ph))


def gen_walk(p, t, v, w):
    _walk(p, t, v, w, run=False)


def gen_run(p, t, v, w):
    _walk(p, t, v, w, run=True)


GRAVITY = 9.81  # m/s^2


def _jump_cycle(t: np.ndarray, period: float, apex: float, start: float) -> tuple[np.ndarray, np.ndarray]:
    """Root height (m) of a jump that obeys gravity, and its crouch (0-1), at times ``t`` (s).

    Flight is ballistic (``apex`` m above standing, acceleration exactly -g); on the ground the root sinks from
    landing into a crouch and rises to take-off along a cubic whose acceleration is upward throughout, falling
    to zero at the bottom. ``start``: the time of the cycle at t=0.
    """
    v0 = np.sqrt(2 * GRAVITY * apex)
    t_flight = 2 * v0 / GRAVITY
    half = (period - t_flight) / 2  # landing -> bottom, bottom -> take-off
    tc = (t + start) % period
    h = np.zeros_like(t)
    air = tc < t_flight
    h[air] = v0 * tc[air] - 0.5 * GRAVITY * tc[air] ** 2
    # time from the nearer of landing / take-off; speed -v0 there, zero at the bottom
    tau = np.where(tc < t_flight + half, tc - t_flight, period - tc)[~air]
    h[~air] = -v0 * tau + v0 / half * tau**2 - v0 / (3 * half**2) * tau**3
    depth = v0 * half / 3
    return h, np.where(air, 0.0, -h / depth)


def gen_jump(p, t, v, w):
    """Jumps in place whose root never falls faster than gravity allows (a body can only push on the floor):
    ballistic flight up to 8 cm x amplitude, a crouch of 20-30 cm between jumps. Each clip starts into the
    crouch, so the ramp from rest lowers the body before the first take-off."""
    period = 1 / (0.7 * v.speed)
    apex = 0.08 * v.amplitude
    t_flight = 2 * np.sqrt(2 * apex / GRAVITY)
    bottom = t_flight + (period - t_flight) / 2
    h, crouch = _jump_cycle(t, period, apex, bottom - 0.25 + (v.phase / (2 * np.pi) - 0.5) * 0.2 * period)
    bend = 0.9 * v.amplitude * w * crouch
    _both_legs(p, bend * 0.8, bend * 0.8, bend * 1.4, bend * 1.4)
    # arms back in the crouch, forward-up from take-off to landing; following the short flight itself swung the
    # hands at 9 m/s
    arms = v.amplitude * w * (0.8 - 1.2 * crouch)
    p.rot("upperarm01.L", -X, arms)
    p.rot("upperarm01.R", -X, arms)
    p.trans[:, 2] += w * h


def gen_arm_raise(p, t, v, w):
    f = 0.35 * v.speed
    s = 0.5 - 0.5 * np.cos(2 * np.pi * f * t)
    lift = v.amplitude * w * 1.3 * s
    p.rot("upperarm01.L", -Y, lift)
    p.rot("upperarm01.R", Y, lift * (0.6 + 0.4 * np.cos(v.phase)))
    p.rot("lowerarm01.L", -X, 0.3 * lift)


def gen_squat(p, t, v, w):
    f = 0.4 * v.speed
    s = v.amplitude * w * (0.5 - 0.5 * np.cos(2 * np.pi * f * t))
    _both_legs(p, 0.9 * s, 0.9 * s, 1.5 * s, 1.5 * s)
    p.rot("spine03", -X, -0.35 * s)
    p.rot("upperarm01.L", -X, 0.9 * s)
    p.rot("upperarm01.R", -X, 0.9 * s)
    p.trans[:, 2] -= 0.22 * s
    p.trans[:, 1] += 0.05 * s


def gen_twist(p, t, v, w):
    f = 0.5 * v.speed
    a = v.amplitude * w * np.sin(2 * np.pi * f * t + v.phase)
    for b in ("spine01", "spine02", "spine03"):
        p.rot(b, Z, 0.28 * a)
    p.rot("upperarm01.L", -Y, 0.3 * np.abs(a))
    p.rot("upperarm01.R", Y, 0.3 * np.abs(a))


def gen_dance(p, t, v, w):
    f = 0.6 * v.speed
    ph = 2 * np.pi * f * t + v.phase
    a = v.amplitude * w
    p.rot("upperarm01.L", -Y, a * (0.7 + 0.6 * np.sin(ph)))
    p.rot("upperarm01.R", Y, a * (0.7 + 0.6 * np.sin(ph + np.pi / 2)))
    p.rot("lowerarm01.L", -X, a * 0.5 * (1 + np.sin(2 * ph)))
    for b in ("spine01", "spine02"):
        p.rot(b, Z, a * 0.2 * np.sin(ph / 2))
    p.rot("spine01", Y, a * 0.12 * np.sin(ph))
    bounce = a * 0.25 * (0.5 - 0.5 * np.cos(2 * ph))
    _both_legs(p, bounce + a * 0.2 * np.sin(ph), bounce - a * 0.2 * np.sin(ph), 1.6 * bounce, 1.6 * bounce)
    p.trans[:, 2] -= 0.08 * bounce
    p.trans[:, 0] += a * 0.04 * np.sin(ph / 2)


def gen_travel(p, t, v, w):
    """A walk that moves and tilts the whole body, which no other kind does: it surges forward and back (up to
    0.9 m/s), leans forward (0-17 degrees) and sideways (+-9) and turns (+-20). Cloth feels these through
    inertia and gravity, which the body-frame images do not show."""
    _walk(p, t, v, w)
    a = v.amplitude * w
    ph = 2 * np.pi * 0.35 * v.speed * t + v.phase
    dt = float(t[1] - t[0]) if len(t) > 1 else 0.0
    p.trans[:, 1] -= np.cumsum(a * 0.9 * np.sin(ph)) * dt  # the body faces -y
    p.rot("root", X, a * (0.15 + 0.15 * np.sin(1.6 * ph + 1.0)))
    p.rot("root", Y, a * 0.15 * np.sin(1.3 * ph + 2 * v.phase))
    p.rot("root", Z, a * 0.35 * np.sin(0.7 * ph))


def gen_gait(p, t, v, w):
    """A walk that uses all three freedoms of the hip, as real gait does and no other kind here: the legs
    spread (up to 22 degrees each) and cross and turn in and out (up to 17), while the stance sinks slowly
    into a crouch (hips 0-29, knees 0-40 degrees bent) and back. On anny ``upperleg01.*`` abducts about -y
    (left) / +y (right) and turns about z."""
    f = 0.9 * v.speed
    ph = 2 * np.pi * f * t + v.phase
    a = v.amplitude * w
    crouch = a * (0.5 - 0.5 * np.cos(2 * np.pi * 0.45 * v.speed * t + 2 * v.phase))
    stance = 0.5 - 0.5 * np.cos(2 * np.pi * 0.35 * v.speed * t + 3 * v.phase)
    _both_legs(
        p,
        a * 0.35 * np.sin(ph) + 0.5 * crouch,
        -a * 0.35 * np.sin(ph) + 0.5 * crouch,
        a * 0.55 * np.clip(np.sin(ph + 1.2), 0, None) + 0.7 * crouch,
        a * 0.55 * np.clip(np.sin(ph + 1.2 + np.pi), 0, None) + 0.7 * crouch,
    )
    spread = a * (0.25 * stance - 0.03)
    p.rot("upperleg01.L", -Y, spread + a * 0.17 * np.sin(ph + np.pi / 2))
    p.rot("upperleg01.R", Y, spread + a * 0.17 * np.sin(ph - np.pi / 2))
    turn = a * 0.12 * stance * np.cos(v.phase)
    p.rot("upperleg01.L", Z, turn + a * 0.17 * np.sin(ph + 0.7))
    p.rot("upperleg01.R", -Z, turn + a * 0.17 * np.sin(ph + 0.7 + np.pi))
    p.rot("upperarm01.L", -X, -a * 0.3 * np.sin(ph))
    p.rot("upperarm01.R", -X, a * 0.3 * np.sin(ph))
    p.rot("spine03", X, 0.2 * crouch)
    p.rot("spine03", Z, a * 0.08 * np.sin(ph))
    p.trans[:, 2] += a * 0.012 * np.abs(np.sin(ph)) - 0.1 * crouch


GENERATORS: dict[str, Callable] = {
    "walk": gen_walk,
    "run": gen_run,
    "jump": gen_jump,
    "armraise": gen_arm_raise,
    "squat": gen_squat,
    "twist": gen_twist,
    "dance": gen_dance,
    "travel": gen_travel,
    "gait": gen_gait,
}


def motion_names() -> list[str]:
    return list(GENERATORS)


def generate_motion(
    kind: str,
    bone_names: list[str],
    *,
    num_frames: int,
    fps: float = 30.0,
    seed: int = 0,
    variation: float = 1.0,
    ramp_s: float = 0.5,
    amplitude: float = 1.0,
    name: str | None = None,
) -> MotionClip:
    """A procedural motion clip.

    Args:
        kind: one of :func:`motion_names`.
        bone_names: the body's bones (J); the clip's poses are (num_frames, J, 3).
        num_frames: T, including the ramp-in from the rest pose.
        fps: frame rate.
        seed: seeds speed, amplitude and phase variation (same seed, same clip).
        variation: 0 gives the canonical motion, 1 the default spread.
        ramp_s: seconds over which the motion fades in from the rest pose.
        amplitude: extra amplitude factor on top of the seeded one (held-out clips beyond the training range).
        name: clip name; defaults to ``f"{kind}_{seed:02d}"``.
    """
    if kind not in GENERATORS:
        raise SkinfreeError(f"unknown motion {kind!r} (known: {', '.join(GENERATORS)})")
    if num_frames < 1:
        raise SkinfreeError(f"a motion needs at least one frame, got {num_frames}")
    rng = np.random.default_rng([seed, sum(map(ord, kind))])
    v = Variation.sample(rng, variation)
    if not 0 < amplitude < 3:
        raise SkinfreeError(f"motion amplitude factor must be in (0, 3), got {amplitude}")
    v.amplitude *= amplitude
    t = np.arange(num_frames) / fps
    w = _ramp(t, ramp_s)
    p = _Pose(bone_names, num_frames)
    # each generator scales its channels by w, so frame 0 is exactly the rest pose
    GENERATORS[kind](p, t, v, w)
    return MotionClip(name or f"{kind}_{seed:02d}", p.poses, p.trans, fps, list(bone_names))


def parse_motion_spec(spec: str) -> tuple[str, int]:
    """``"walk_03"`` -> ("walk", 3): clip names double as generator specs (see :func:`parse_motion_name`)."""
    kind, seed, _ = parse_motion_name(spec)
    return kind, seed


def parse_motion_name(spec: str) -> tuple[str, int, float]:
    """``"walk_03"`` -> ("walk", 3, 1.0); ``"dance_07_a135"`` -> ("dance", 7, 1.35): kind, seed and an extra
    amplitude factor in percent."""
    amp = 1.0
    head, _, last = spec.rpartition("_")
    if head and last.startswith("a") and last[1:].isdigit():
        amp, spec = int(last[1:]) / 100.0, head
    kind, _, seed = spec.rpartition("_")
    if not kind or not seed.isdigit() or kind not in GENERATORS:
        raise SkinfreeError(
            f"{spec!r} is not a motion name: expected <kind>_<seed>[_a<amplitude %>] with kind in "
            f"{', '.join(GENERATORS)}, a built-in mocap clip <name>@<start s>-<end s>, or a motion file"
        )
    return kind, int(seed), amp
