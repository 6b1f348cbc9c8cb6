"""Dataset presets: which garments, body shapes and motions to simulate, and the train/val/test split.

Validation clips are held out from training and are where choices are made; test clips are measured once
the choices are fixed.

Test clips are motions the training set never sees: real motion capture of a subject no training clip comes
from, a whole procedural kind and amplitudes beyond the training range, the way VTO holds out whole mocap
sequences. Motion entries are described in :func:`skinfree.data.generate.motion_record`.
"""

from __future__ import annotations

from dataclasses import asdict, dataclass, field

from skinfree.errors import SkinfreeError

ALL_KINDS = ("walk", "run", "jump", "armraise", "squat", "twist", "dance")


@dataclass
class GarmentSpec:
    """A garment to build: ``builtin`` name (or ``"file"``), template name, builder keyword arguments."""

    name: str
    builtin: str
    kwargs: dict = field(default_factory=dict)
    path: str | None = None  # mesh file for imported garments
    loose: bool | None = None
    # SimConfig fields this garment's clips are simulated with, over the dataset's (manifest "sim_templates")
    sim: dict = field(default_factory=dict)


@dataclass
class Preset:
    name: str
    garments: list[GarmentSpec]
    body_shapes: dict[str, list[float]]
    train_motions: list[str]
    test_motions: list[str]
    num_frames: int
    # held out from training like the test clips, but the clips every default and probe is chosen on
    val_motions: list[str] = field(default_factory=list)
    fps: float = 30.0
    settle_frames: int = 20
    substeps: int = 10
    description: str = ""
    ramp_s: float = 0.5  # motions fade in from the rest pose over this time
    drape_s: float = 1.5  # templates settle under gravity this long before any clip (0: as built)

    def to_dict(self) -> dict:
        return asdict(self)


AVERAGE = [0.5] * 6

# newton's VBD feeds a swinging sheet energy (experiments/sim_energy.py): on a motionless body the skirt
# swayed 17 mm RMS and the dress 25 mm, regrowing after a damped drape (experiments/sim_still.py); 10/s of drag
# leaves 6 and 8 mm.
BENCHMARK_SIM = {"skirt": {"air_damping": 10.0}, "dress": {"air_damping": 10.0}}


def _motions(kinds, seeds) -> list[str]:
    return [f"{k}_{s:02d}" for s in seeds for k in kinds]


def _window(clip: str, start: float, num_frames: int, fps: float = 30.0, ramp_s: float = 0.5) -> str:
    """A built-in mocap window that fills ``num_frames`` after the ramp-in from rest."""
    end = start + (num_frames - 1) / fps - ramp_s
    return f"{clip}@{start:g}-{end:.4g}"


def _preset(name: str) -> Preset:
    if name == "tiny":
        return Preset(
            "tiny",
            [GarmentSpec("tshirt", "tshirt", {"edge": 0.03})],
            {"s0": AVERAGE},
            ["walk_00"],
            ["armraise_01"],
            num_frames=16,
            settle_frames=8,
            substeps=8,
            drape_s=0.5,
            ramp_s=0.2,  # short clips: move within them
            description="2 short clips of a coarse t-shirt for tests (seconds)",
        )
    if name == "demo":
        return Preset(
            "demo",
            [GarmentSpec("tshirt", "tshirt", {"edge": 0.02})],
            {"s0": AVERAGE},
            # two seeds per kind: with one (6 clips) the position network over-fits after 250 steps and adds 7 %
            # to its base's validation RMSE, with two 4 % to a base 7 % better (11.41 mm against 11.92)
            _motions(("walk", "run", "armraise", "squat", "twist", "dance"), [0, 1]),
            [_window("131_01_walk", 4.6, 40), "dance_05"],
            num_frames=40,
            # another person's walk and another dance seed, as the test clips are a walk and a dance
            val_motions=[_window("humanoid3d_walk", 1.0, 40), "dance_03"],
            settle_frames=15,
            drape_s=1.0,
            description="one loose t-shirt, 12 training clips, 2 validation clips (a DeepMimic walk, a dance), "
            "a held-out CMU walk and dance (minutes on 2 cores)",
        )
    if name == "benchmark":
        n = 75
        return Preset(
            "benchmark",
            [GarmentSpec(g, g, sim=BENCHMARK_SIM.get(g, {})) for g in ("tshirt", "pants", "skirt", "dress")],
            {"s0": AVERAGE},
            # 6 procedural kinds x 2 seeds + 12 gaits + 2 windows of CMU 01_01 + 5 DeepMimic clips = 31 training
            # clips per garment; gait is the one kind that spreads and turns the hips, as real walking does; the
            # held-out mocap error fell from 3 to 12 gait seeds and is flat from 12 to 17; DeepMimic's clips are
            # real walking, running, jumping and dancing (whose subjects are not recorded)
            _motions(("walk", "run", "armraise", "squat", "twist", "dance"), [0, 1]) + _motions(("gait",), range(12))
            + [_window("01_01_jumps", 4.0, n), _window("01_01_jumps", 10.5, n)]  # crouches and jumps
            + [_window(f"humanoid3d_{c}", 0.0, n) for c in ("walk", "run", "jump", "dance_a", "dance_b")],
            # test: CMU subject 131 (no training clip comes from it; its walk window ends before the stylised stop
            # at 6 s, whose 85 degree knee lift tore the skirt and dress), the procedural jump (a kind no procedural
            # training clip has; CMU 01_01 and DeepMimic jumps are in training, so jumping as such is not held out)
            # and two motions past the seeded amplitudes: the arm raise at 1.14x and the dance at 1.32x the largest
            # training clip of their kind (seeded factors 0.78-1.16, times 1.35 on seed 7)
            [_window("131_01_walk", 4.0, n), _window("131_03_hop", 3.0, n), "jump_07", "dance_07_a135",
             "armraise_07_a135"],
            # validation, where settings are chosen: another window of CMU 01_01, a gait seed and a dance at 1.19x
            # the largest training dance
            val_motions=[_window("01_01_jumps", 7.0, n), "gait_12", "dance_10_a120"],
            num_frames=n,
            settle_frames=15,
            description="four garments with ease (t-shirt, pants, skirt, dress), 31 training, 3 validation and 5 test "
            "clips each, 7, 1 and 2 of them real motion capture (hours on 2 cores)",
        )
    if name == "multi":
        dresses = [
            GarmentSpec("dress_short", "dress", {"length": 0.75, "flare": 0.5, "name": "dress_short"}),
            GarmentSpec("dress_mid", "dress", {"length": 0.9, "flare": 0.7, "name": "dress_mid"}),
            GarmentSpec("dress_wide", "dress", {"length": 0.95, "flare": 1.0, "name": "dress_wide"}),
        ]
        return Preset(
            "multi",
            dresses,
            {"s0": AVERAGE, "s_tall": [0.5, 0.5, 0.5, 0.5, 0.8, 0.5], "s_heavy": [0.5, 0.5, 0.6, 0.8, 0.5, 0.5]},
            ["walk_00", "twist_00", "dance_00"],
            ["walk_06"],
            num_frames=30,
            description="3 dress variants x 3 body shapes (generalisation across garments and shapes)",
        )
    raise SkinfreeError(f"unknown preset {name!r} (known: {', '.join(PRESETS)})")


PRESETS = ("tiny", "demo", "benchmark", "multi")


def get_preset(name: str) -> Preset:
    """The preset called ``name`` (one of :data:`PRESETS`)."""
    return _preset(name)
