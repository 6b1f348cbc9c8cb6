import numpy as np
import pytest
import trimesh

from skinfree.errors import SkinfreeError
from skinfree.garments.builtin import builtin_names, make_builtin
from skinfree.garments.fitting import body_trimesh, boundary_loops, signed_distance
from skinfree.garments.importer import import_garment
from skinfree.garments.template import GarmentTemplate


@pytest.fixture(scope="module")
def body_mesh(body):
    return body_trimesh(body.rest_vertices().numpy(), body.faces.numpy())


@pytest.mark.parametrize("name", builtin_names())
def test_builtin_garments_fit_the_rest_body(body, body_mesh, name, tmp_path):
    g = make_builtin(name, body)
    assert g.garment_type == name and 300 < g.num_vertices < 5000
    d = signed_distance(g.vertices.astype(np.float64), body_mesh)
    assert (d > 0).mean() > 0.995, "template must start outside the body"
    assert np.median(d) < 0.06, "a fitted garment stays close to the body"
    assert len(g.pins) > 0 and len(g.pins) == len(g.pin_body_vertices)
    assert g.loose == (name in ("skirt", "dress"))
    g.save(tmp_path / "g.npz")
    r = GarmentTemplate.load(tmp_path / "g.npz")
    assert np.array_equal(r.vertices, g.vertices) and np.array_equal(r.faces, g.faces)
    assert np.array_equal(r.pins, g.pins) and r.garment_type == g.garment_type


def test_tshirt_has_collar_waist_and_sleeves(body):
    g = make_builtin("tshirt", body)
    assert len(boundary_loops(g.faces)) == 4  # collar, hem, two sleeves


def _quad_tube(path, radius=0.18, z0=-0.05, z1=0.3, n=24, rings=8):
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    zs = np.linspace(z1, z0, rings)
    v = np.array([[radius * np.cos(t), 0.6 * radius * np.sin(t), z] for z in zs for t in a])
    lines = ["v %f %f %f" % tuple(p) for p in v]
    for r in range(rings - 1):
        for k in range(n):
            i = r * n + k
            j = r * n + (k + 1) % n
            lines.append(f"f {i + 1} {i + n + 1} {j + n + 1} {j + 1}")
    path.write_text("\n".join(lines) + "\n")
    return len(v), (rings - 1) * n


def test_import_quads_are_triangulated_and_pushed_out(body, body_mesh, tmp_path):
    nv, nq = _quad_tube(tmp_path / "tube.obj")
    g = import_garment(tmp_path / "tube.obj", body)
    assert g.num_vertices == nv and len(g.faces) == 2 * nq
    assert (signed_distance(g.vertices.astype(np.float64), body_mesh) > 0).all()
    assert len(g.pins) == 24  # the top ring


def test_import_bad_meshes(body, tmp_path):
    (tmp_path / "empty.obj").write_text("# nothing\n")
    with pytest.raises(SkinfreeError, match="empty|no triangle|not a triangle"):
        import_garment(tmp_path / "empty.obj", body)
    (tmp_path / "nan.obj").write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    with pytest.raises(SkinfreeError, match="non-finite"):
        import_garment(tmp_path / "nan.obj", body)
    (tmp_path / "far.obj").write_text("v 0 0 5\nv 0.1 0 5\nv 0 0.1 5\nf 1 2 3\n")
    with pytest.raises(SkinfreeError, match="far from the body"):
        import_garment(tmp_path / "far.obj", body)
    trimesh.PointCloud(np.random.rand(10, 3)).export(tmp_path / "points.ply")
    with pytest.raises(SkinfreeError, match="not a triangle surface|empty"):
        import_garment(tmp_path / "points.ply", body)
    with pytest.raises(SkinfreeError, match="does not exist"):
        import_garment(tmp_path / "missing.obj", body)
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(SkinfreeError, match="unsupported"):
        import_garment(tmp_path / "x.txt", body)


def _loop_stats(g, body_mesh):
    loops = boundary_loops(g.faces)
    d = signed_distance(g.vertices.astype(np.float64), body_mesh)
    return loops, d


def test_tshirt_hangs_loose_to_the_hips_with_a_free_hem(body, body_mesh):
    g = make_builtin("tshirt", body)
    loops, d = _loop_stats(g, body_mesh)
    hem = min(loops, key=lambda l: g.vertices[l, 2].mean())
    assert g.vertices[hem, 2].mean() < -0.05, "the hem hangs below the waist, to the hips"
    assert not np.isin(hem, g.pins).any(), "the hem is free"
    assert np.median(d[hem]) > 0.02, "the hem stands off the body (ease)"
    sleeves = [l for l in loops if abs(g.vertices[l, 0].mean()) > 0.15]
    # a second skin sits 9-12 mm off the arm; these sleeves stand off about 15 mm at the hem before draping
    assert len(sleeves) == 2 and all(np.median(d[s]) > 0.013 for s in sleeves), "loose short sleeves"
    assert g.num_vertices > 2500, "enough vertices for wrinkles"
    assert g.fabric == "cotton_jersey"


def test_pants_have_thigh_ease_and_free_ankles(body, body_mesh):
    g = make_builtin("pants", body)
    loops, d = _loop_stats(g, body_mesh)
    hems = [l for l in loops if g.vertices[l, 2].mean() < -0.6]
    assert len(hems) == 2 and not any(np.isin(h, g.pins).any() for h in hems)
    thigh = (g.vertices[:, 2] < -0.25) & (g.vertices[:, 2] > -0.4)
    assert np.median(d[thigh]) > 0.02, "ease at the thigh"
    assert np.median(d[hems[0]]) > 0.025, "a straight leg stands off the ankle"
    assert g.fabric == "woven_cotton"


def test_fabrics_are_real_and_follow_the_mesh_resolution():
    from skinfree.sim.fabric import FABRICS, GARMENT_FABRIC

    jersey, woven = FABRICS["cotton_jersey"], FABRICS["woven_cotton"]
    assert set(GARMENT_FABRIC.values()) <= set(FABRICS)
    # knits stretch and bend more easily than wovens, and weigh less
    assert jersey.young_2d < woven.young_2d and jersey.bending_rigidity < woven.bending_rigidity
    assert 0.1 < jersey.density < woven.density < 0.4
    for fab in FABRICS.values():  # cantilever bending length (B / weight)^(1/3) of real cloth: 1-3 cm
        c = (fab.bending_rigidity / (fab.density * 9.81)) ** (1 / 3)
        assert 0.008 < c < 0.03
    assert jersey.edge_ke(0.01) == pytest.approx(2 * jersey.edge_ke(0.02))


def test_rest_shape_and_fabric_survive_save_and_load(body, tmp_path):
    g = make_builtin("skirt", body)
    sewn = g.vertices + np.float32(0.001)
    from dataclasses import replace

    d = replace(g, rest_shape=sewn)
    d.save(tmp_path / "d.npz")
    r = GarmentTemplate.load(tmp_path / "d.npz")
    assert np.array_equal(r.rest_shape, sewn) and np.array_equal(r.sewn_vertices, sewn)
    assert r.fabric == "woven_cotton"
    with pytest.raises(SkinfreeError):
        replace(g, rest_shape=sewn[:-1])


@pytest.mark.slow
def test_drape_settles_on_the_body_and_keeps_the_sewn_shape(body, body_mesh):
    from skinfree.sim.cloth import SimConfig, drape

    g = make_builtin("tshirt", body, edge=0.035)
    d = drape(g, body.rest_vertices().numpy(), body.faces.numpy(), seconds=0.4, config=SimConfig(substeps=6))
    assert np.array_equal(d.rest_shape, g.vertices), "the sewn shape stays the cloth's rest state"
    moved = np.linalg.norm(d.vertices - g.vertices, axis=1)
    assert moved.max() > 0.003, "gravity moved the cloth"
    assert np.allclose(d.vertices[g.pins], g.vertices[g.pins], atol=1e-4), "the collar holds"
    assert (signed_distance(d.vertices.astype(np.float64), body_mesh) > -0.002).mean() > 0.995


@pytest.mark.slow
def test_authored_usd_shirt_imports(body, body_mesh):
    """newton's sewn shirt (Apache-2.0, shipped in its package) through the importer: cm, y-up -> m, z-up."""
    from pathlib import Path

    import newton

    path = Path(newton.__file__).parent / "examples" / "assets" / "unisex_shirt.usd"
    g = import_garment(path, body, name="unisex_shirt")
    assert g.num_vertices > 5000 and np.ptp(g.vertices[:, 2]) < 1.0, "centimetres became metres"
    d = signed_distance(g.vertices.astype(np.float64), body_mesh)
    assert (d > 0).mean() > 0.995 and np.median(d) < 0.06
    assert g.vertices[g.pins, 2].mean() > 0.3, "the collar (highest loop) is pinned"
