"""Fabric parameters of real cloth, in the units newton's VBD solver takes.

newton's triangle element is an isotropic membrane with Lamé parameters ``tri_ke`` (mu) and ``tri_ka``
(lambda) in N/m (modulus x thickness); its 2D Young's modulus is E = 4 mu (lambda + mu) / (lambda + 2 mu).
Its bending element stores E = 1/2 (edge_ke * rest edge length) (theta - theta0)^2 per edge, so a bending
rigidity B (N m, as measured by KES-FB2 or a cantilever) maps to edge_ke = B / h with h the triangle height
across the edge (about 0.87 x edge length): the stiffness must follow the mesh resolution
(:meth:`Fabric.edge_ke`).

Sources of the values (typical, not one specific bolt of cloth):
- areal density: fabric weight as sold, in g/m^2 (single jersey 140-180, shirting/twill 200-280);
- tensile: Kawabata KES-FB1 strips extend by EMT at 500 gf/cm (490 N/m): woven cotton 3-6 %, single jersey
  15-25 %, giving secant E x thickness of roughly 1e4 and 2.5e3 N/m;
- shear: KES-FB1 shear stiffness G of woven cotton is 0.5-2 gf/(cm deg), i.e. 30-110 N/m per radian, far
  below its tensile stiffness; an isotropic membrane cannot hold both, so mu is a compromise that keeps
  stretch near the measured value;
- bending: KES-FB2 bending rigidity B of jersey 0.01-0.03 gf cm^2/cm, of woven cotton 0.05-0.15
  (1 gf cm^2/cm = 9.81e-5 N m); the cantilever bending length (B / weight)^(1/3) of both is 1-2 cm, as for
  real garments;
- friction: textile on skin 0.3-0.6 (skin-tribology reviews, e.g. Derler & Gerhardt, Tribol. Lett. 2012).
"""

from __future__ import annotations

from dataclasses import asdict, dataclass

import numpy as np

from skinfree.errors import SkinfreeError


@dataclass(frozen=True)
class Fabric:
    """One fabric.

    Attributes:
        name: key in :data:`FABRICS`.
        density: areal density, kg/m^2.
        mu: membrane shear Lamé parameter x thickness, N/m (newton ``tri_ke``).
        lam: membrane Lamé lambda x thickness, N/m (newton ``tri_ka``).
        bending_rigidity: B, N m.
        friction: Coulomb friction against skin.
        damping: membrane damping (newton ``tri_kd``), s.
    """

    name: str
    density: float
    mu: float
    lam: float
    bending_rigidity: float
    friction: float
    damping: float = 1e-4

    @property
    def young_2d(self) -> float:
        """2D Young's modulus x thickness, N/m."""
        return 4 * self.mu * (self.lam + self.mu) / (self.lam + 2 * self.mu)

    def edge_ke(self, mean_edge_length: float) -> float:
        """newton's ``edge_ke`` (N) for a mesh of this mean edge length (m)."""
        return self.bending_rigidity / (0.87 * max(mean_edge_length, 1e-4))

    def to_dict(self) -> dict:
        return asdict(self)


FABRICS: dict[str, Fabric] = {
    # single cotton jersey, 160 g/m^2: EMT ~20 % -> E h ~2.7e3 N/m; B 0.02 gf cm^2/cm
    "cotton_jersey": Fabric("cotton_jersey", density=0.16, mu=1.0e3, lam=1.0e3, bending_rigidity=2.0e-6,
                            friction=0.4),
    # plain/twill woven cotton, 240 g/m^2: EMT ~4 % -> E h ~9e3 N/m; B 0.1 gf cm^2/cm
    "woven_cotton": Fabric("woven_cotton", density=0.24, mu=3.0e3, lam=6.0e3, bending_rigidity=1.0e-5,
                           friction=0.45),
}

# which fabric each built-in garment is cut from
GARMENT_FABRIC = {"tshirt": "cotton_jersey", "dress": "cotton_jersey", "pants": "woven_cotton",
                  "skirt": "woven_cotton", "custom": "cotton_jersey"}


def get_fabric(name: str) -> Fabric:
    """The fabric called ``name`` (a key of :data:`FABRICS`)."""
    if name not in FABRICS:
        raise SkinfreeError(f"unknown fabric {name!r} (known: {', '.join(FABRICS)})")
    return FABRICS[name]


def mean_edge_length(vertices: np.ndarray, faces: np.ndarray) -> float:
    """Mean edge length (m) of a triangle mesh (each interior edge counted twice; fine for a mean)."""
    v = np.asarray(vertices, np.float64)
    f = np.asarray(faces)
    e = np.concatenate([v[f[:, 1]] - v[f[:, 0]], v[f[:, 2]] - v[f[:, 1]], v[f[:, 0]] - v[f[:, 2]]])
    return float(np.linalg.norm(e, axis=1).mean())
