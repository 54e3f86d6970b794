"""Adaptive refinement: a conforming mesh, its attributes, determinism, where it refines, and the error it removes."""

import numpy as np
import pytest

from prtbake.cli import main
from prtbake.mesh import Mesh
from prtbake.refine import edges, refine_bake, split_edges, subdivide
from prtbake.study.surface import box_on_floor
from prtbake.transfer import load_transfer, save_transfer

#: small bakes: the box's contact shadow is visible at 4 bands and 128 samples
BAKE = dict(n_bands=4, samples=128, seed=3)


@pytest.fixture
def tri_obj(tmp_path):
    p = tmp_path / "tri.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    return p


def _geo_edge_use(vertices, faces):
    """{(position a, position b): faces using it}, positions as exact byte strings (a < b)."""
    use = {}
    for f in faces:
        for k in range(3):
            a, b = vertices[f[k]].tobytes(), vertices[f[(k + 1) % 3]].tobytes()
            key = (min(a, b), max(a, b))
            use[key] = use.get(key, 0) + 1
    return use


def _boundary(vertices, faces):
    use = _geo_edge_use(vertices, faces)
    return [k for k, n in use.items() if n == 1]


def _length(edge_keys):
    return sum(float(np.linalg.norm(np.frombuffer(a) - np.frombuffer(b))) for a, b in edge_keys)


def _closed_box():
    """The box of box_on_floor alone: closed, 24 vertices with split (flat) normals along every edge."""
    m = box_on_floor()
    keep = np.arange(4, 28)
    return Mesh.from_arrays(m.vertices[keep], m.faces[2:] - 4, m.normals[keep])


@pytest.fixture(scope="module")
def refined_box():
    m = box_on_floor()
    return m, refine_bake(m, tol=0.1, max_vertices=800, bake_kwargs=dict(BAKE, workers=2))


def test_random_splits_of_a_closed_mesh_stay_closed():
    # split random geometric edges three times over: every edge (by position) is still shared by exactly
    # two faces, so no crack opened where the box's copies of an edge (split normals) meet
    rng = np.random.default_rng(11)
    m = _closed_box()
    for _ in range(3):
        es = edges(m)
        m, sv, parent = split_edges(m, rng.random(es.n_geo) < 0.4, es)
        assert set(_geo_edge_use(m.vertices, m.faces).values()) == {2}
    # the copies of a split edge got bit-identical midpoints; normals stay unit and flat per side
    assert np.allclose(np.linalg.norm(m.normals, axis=1), 1.0, rtol=0, atol=1e-15)
    V, F = m.vertices, m.faces
    fn = np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]])
    fn /= np.linalg.norm(fn, axis=1, keepdims=True)
    # every corner's normal is its flat face's normal (split normals kept, winding kept)
    for k in range(3):
        assert np.allclose(m.normals[F[:, k]], fn, rtol=0, atol=1e-12)


def test_area_is_kept_and_red_green_counts():
    m = box_on_floor()
    es = edges(m)
    split = np.zeros(es.n_geo, dtype=bool)
    split[es.ve_geo[0]] = True  # one edge: its faces become two each
    out, sv, parent = split_edges(m, split, es)
    n_faces_on_edge = sum(1 for f in es.face_ve for k in range(3) if es.ve_geo[f[k]] == es.ve_geo[0])
    assert len(out.faces) == len(m.faces) + n_faces_on_edge
    assert subdivide(m, 1).faces.shape[0] == 4 * len(m.faces)

    def area(mesh):
        V, F = mesh.vertices, mesh.faces
        return 0.5 * np.linalg.norm(np.cross(V[F[:, 1]] - V[F[:, 0]], V[F[:, 2]] - V[F[:, 0]]), axis=1).sum()

    # splitting at midpoints covers the same surface: the area agrees to the rounding of 16 sums of ~1e1
    assert area(subdivide(m, 2)) == pytest.approx(area(m), rel=1e-13)


def test_refined_boundary_is_the_input_boundary_split(refined_box):
    m, tf = refined_box
    assert tf.meta["refine"]["added"] > 0
    before = _boundary(m.vertices, m.faces)
    for mesh in (tf, subdivide(m, 2)):  # the refined mesh, and one whose outline is split for certain
        _check_split_boundary(before, _boundary(mesh.vertices, mesh.faces))
    fine = subdivide(m, 2)
    assert len(_boundary(fine.vertices, fine.faces)) == 4 * len(before)
    # the box stays closed: its edges are still shared by exactly two of its faces
    floor = (tf.vertices[tf.faces][:, :, 1] == 0).all(axis=1) & (tf.normals[tf.faces[:, 0], 1] == 1)
    box = np.flatnonzero(~floor)
    assert set(_geo_edge_use(tf.vertices, tf.faces[box]).values()) == {2}


def _check_split_boundary(before, after):
    # summed lengths of float64 edges of ~1: equal to ~1e-15 relative
    assert _length(after) == pytest.approx(_length(before), rel=1e-12)
    # every refined boundary edge lies on an input boundary edge (collinear, within it)
    segs = [(np.frombuffer(a), np.frombuffer(b)) for a, b in before]
    for a, b in after:
        pa, pb = np.frombuffer(a), np.frombuffer(b)
        assert any(np.linalg.norm(np.cross(q - p, pa - p)) < 1e-12 and np.linalg.norm(np.cross(q - p, pb - p)) < 1e-12
                   and np.dot(pa - p, q - p) >= -1e-12 and np.dot(pa - q, p - q) >= -1e-12 for p, q in segs)


def test_refinement_goes_to_the_contact_shadow(refined_box):
    m, tf = refined_box
    r = tf.meta["refine"]
    assert r["input_vertices"] == m.n_vertices and r["vertices"] == len(tf.vertices) == m.n_vertices + r["added"]
    new = tf.vertices[m.n_vertices:]
    on_floor = new[np.abs(new[:, 1]) == 0.0]
    assert len(on_floor) > 20
    # the floor is 4 x 4 and the box 0.8 x 0.8: refinement crowds round the box (its shadow and occlusion)
    dist = np.max(np.abs(on_floor[:, [0, 2]]), axis=1)  # Chebyshev distance from the box's axis
    assert np.median(dist) < 1.0
    # new vertices take their edge's attributes: grey albedo, node 0, no source record
    assert (tf.vertex_index[m.n_vertices:] == -1).all() and (tf.vertex_node == 0).all()
    assert np.allclose(tf.albedo, 0.8)


def test_added_vertices_carry_one_full_count_bake_of_the_refined_mesh(refined_box):
    """The passes test candidates at a quarter of the samples; what the file keeps for every added vertex is
    one bake at the full count on the refined mesh, the input's vertices skipped: the same bytes as that bake
    made directly.  Bakes: the input, two candidate halves a pass, that one."""
    import dataclasses

    from prtbake.bake import bake

    m, tf = refined_box
    r = tf.meta["refine"]
    assert r["added"] > 0 and len(tf.meta["timing"]["bake_seconds"]) == 1 + 2 * r["passes"] + 1
    refined = Mesh.from_arrays(tf.vertices, tf.faces, tf.normals)
    refined = dataclasses.replace(refined, orphan=refined.orphan | (np.arange(len(tf.vertices)) < m.n_vertices))
    direct = bake(refined, **dict(BAKE, workers=2))
    assert direct.transfer[m.n_vertices:].tobytes() == tf.transfer[m.n_vertices:].tobytes()


def test_no_refinement_on_an_open_plane(capsys):
    plane = Mesh.from_arrays([[-1, 0, -1], [1, 0, -1], [1, 0, 1], [-1, 0, 1]], [[0, 2, 1], [0, 3, 2]])
    notes = []
    tf = refine_bake(plane, tol=0.01, bake_kwargs=BAKE, log=notes.append)
    r = tf.meta["refine"]
    assert (r["added"], r["passes"], r["stopped"]) == (0, 0, "tolerance met")
    assert len(tf.vertices) == 4 and any("0 vertices added" in n for n in notes)


def test_deterministic_for_any_worker_count():
    m = box_on_floor()
    a = refine_bake(m, tol=0.15, max_vertices=300, bake_kwargs=dict(BAKE, workers=1))
    b = refine_bake(m, tol=0.15, max_vertices=300, bake_kwargs=dict(BAKE, workers=2))
    assert a.transfer.tobytes() == b.transfer.tobytes()
    assert a.vertices.tobytes() == b.vertices.tobytes() and a.faces.tobytes() == b.faces.tobytes()
    assert a.meta["mesh_hash"] == b.meta["mesh_hash"]


def test_dask_route_gives_the_same_bytes():
    pytest.importorskip("distributed")
    m = box_on_floor()
    kw = dict(tol=0.15, max_vertices=200, max_passes=2)
    a = refine_bake(m, bake_kwargs=dict(BAKE, workers=2), **kw)
    b = refine_bake(m, bake_kwargs=dict(BAKE, scheduler="local", dask_workers=2), **kw)
    assert a.transfer.tobytes() == b.transfer.tobytes() and a.faces.tobytes() == b.faces.tobytes()
    assert b.meta["timing"]["route"] == "dask"


def test_glb_and_npz_round_trip_with_attributes(tmp_path, refined_box):
    trimesh = pytest.importorskip("trimesh")
    _, tf = refined_box
    for suffix in (".npz", ".glb"):
        path = save_transfer(tmp_path / f"r{suffix}", tf)
        back = load_transfer(path)
        assert back.meta["refine"] == tf.meta["refine"]
        np.testing.assert_array_equal(back.transfer, tf.transfer)
        np.testing.assert_array_equal(back.faces, tf.faces)
        np.testing.assert_array_equal(back.vertex_index, tf.vertex_index)
    scene = trimesh.load(tmp_path / "r.glb", process=False)
    g = next(iter(scene.geometry.values()))
    assert len(g.vertices) == len(tf.vertices) and len(g.faces) == len(tf.faces)
    attrs = g.vertex_attributes
    assert {"_TRANSFER0", "_ALBEDO", "_VERTEX_NODE", "_VERTEX_INDEX"} <= set(attrs)
    np.testing.assert_array_equal(np.asarray(attrs["_TRANSFER0"])[:, :4], tf.transfer[:, :4])
    np.testing.assert_array_equal(np.asarray(attrs["_VERTEX_INDEX"]).ravel(), tf.vertex_index.astype(np.float32))


def test_per_pixel_error_falls(refined_box):
    from prtbake.pixeltruth import pixel_ground_truth, relative_rmse
    from prtbake.raycast import RayScene
    from prtbake.render import frame_mesh
    from prtbake.scenes import resolve_probe
    from prtbake.study.surface import render_transfer
    from prtbake.bake import bake

    m, tf = refined_box
    light = resolve_probe("procedural:sky", n_bands=4, window="none", height=64)
    cam = frame_mesh(m.vertices, width=64, height=48)
    truth = pixel_ground_truth(RayScene(m.vertices, m.faces), m.vertices, m.faces, m.normals, m.albedo, light.image,
                               cam, samples=64, seed=4)
    e_in = relative_rmse(render_transfer(bake(m, **BAKE), light, cam), truth)
    e_ref = relative_rmse(render_transfer(tf, light, cam), truth)
    # measured 0.25 -> 0.12 (the contact shadow the floor's two triangles cannot show); a seeded run, so the
    # margin covers only other machines' float kernels, which move these figures by ~1e-6
    assert e_ref < 0.75 * e_in, (e_in, e_ref)


@pytest.mark.parametrize("argv, match", [
    (["--refine", "yes"], "--refine must be 'auto' or 'off'"),
    (["--refine", "auto", "--max-vertices", "3"], "--max-vertices must be an integer of at least the input's 4"),
    (["--refine", "auto", "--max-vertices", "many"], "--max-vertices must be an integer"),
    (["--max-vertices", "100"], "--max-vertices is the budget of --refine auto"),
    (["--refine", "auto", "--checkpoint"], "cannot --checkpoint or --resume"),
    (["--refine", "auto", "--refine-weight", "volume"], "--refine-weight must be 'edge' or 'area', got 'volume'"),
    (["--refine-weight", "area"], "--refine-weight applies to --refine auto"),
])
def test_cli_bad_refine_flags(tmp_path, tri_obj, capsys, argv, match):
    out = tmp_path / "o.npz"
    assert main(["bake", str(tri_obj), "-o", str(out), "--quiet", *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("prtbake: error:") and len(err.splitlines()) == 1 and match in err, err
    assert not out.exists()


def test_cli_budget_note(tmp_path, capsys):
    from prtbake.study.surface import box_on_floor as bof

    m = bof()
    obj = tmp_path / "box.obj"
    lines = [f"v {x} {y} {z}" for x, y, z in m.vertices.tolist()] + [f"vn {x} {y} {z}" for x, y, z in m.normals.tolist()]
    lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in m.faces]
    obj.write_text("\n".join(lines) + "\n")
    out = tmp_path / "r.glb"
    assert main(["bake", str(obj), "-o", str(out), "--refine", "auto", "--max-vertices", "40", "--tol", "0.1",
                 "--bands", "4", "--samples", "128"]) == 0
    err = capsys.readouterr().err
    assert "--max-vertices 40 reached before --tol 0.1" in err
    r = load_transfer(out).meta["refine"]
    assert r["stopped"] == "budget reached" and 28 < r["vertices"] <= 40 and r["edges_over_tol"] > 0
    # the refined file works unchanged downstream
    assert main(["relight", str(out), "--probe", "procedural:sky", "-o", str(tmp_path / "rad.npz")]) == 0
    assert main(["render", str(out), "--probe", "procedural:sky", "--size", "32x24", "-o",
                 str(tmp_path / "img.png")]) == 0
    assert (tmp_path / "img.png").stat().st_size > 0


def test_study_surface_quick_trends(tmp_path):
    import csv

    pytest.importorskip("matplotlib")
    assert main(["study", "surface", "--quick", "-o", str(tmp_path), "--figure", str(tmp_path / "side.png")]) == 0
    with open(tmp_path / "surface.csv", newline="") as fh:
        rows = list(csv.DictReader(fh))
    assert (tmp_path / "surface.png").stat().st_size > 0 and (tmp_path / "side.png").stat().st_size > 0
    err = {(r["variant"], r["level_or_tol"]): float(r["rel_rmse"]) for r in rows}
    verts = {(r["variant"], r["level_or_tol"]): int(r["vertices"]) for r in rows}
    base = err[("input", "0")]
    # seeded runs: measured 0.251 (input), 0.242 / 0.168 (x4 / x16), 0.122 / 0.140 (adaptive 0.3 / 0.1); the
    # margins are for other machines' float kernels only, which move these by ~1e-6
    assert err[("uniform", "16")] < err[("uniform", "4")] < base
    adaptive = sorted((float(k[1]), v) for k, v in err.items() if k[0] == "adaptive")
    assert all(e < 0.8 * base for _, e in adaptive)
    # a tighter tolerance adds vertices
    counts = [verts[("adaptive", f"{t:g}")] for t, _ in sorted(adaptive, reverse=True)]
    assert counts == sorted(counts) and counts[0] > verts[("input", "0")]


@pytest.mark.parametrize("kw", [dict(mode="interreflected", bounces=1, samples=64, n_bands=3),
                                dict(n_bands="auto", samples=64, tol=0.2),
                                dict(mode="unshadowed", n_bands=3)])
def test_other_modes_refine_into_valid_files(tmp_path, kw):
    m = box_on_floor()
    tf = refine_bake(m, tol=0.1, max_vertices=120, bake_kwargs=dict(kw, seed=1))
    save_transfer(tmp_path / "x.npz", tf)  # validates shapes, bands and the mesh hash
    back = load_transfer(tmp_path / "x.npz")
    assert back.transfer.shape[0] == len(back.vertices) == tf.meta["refine"]["vertices"]
    if kw.get("mode") == "unshadowed":
        # the closed form depends on the normal alone: flat faces with flat normals have nothing to refine
        assert tf.meta["refine"]["added"] == 0
    else:
        assert tf.meta["refine"]["added"] > 0


def test_viewer_serves_a_refined_glb(tmp_path, refined_box):
    import http.client

    from prtbake.viewer.server import ViewerServer

    _, tf = refined_box
    path = save_transfer(tmp_path / "r.glb", tf)
    with ViewerServer(str(path), "procedural:sky") as s:
        conn = http.client.HTTPConnection("127.0.0.1", s.port, timeout=10)
        try:
            conn.request("GET", "/api/transfer/0.bin")
            r = conn.getresponse()
            body = r.read()
        finally:
            conn.close()
    assert r.status == 200
    t = np.frombuffer(body, "<f4").reshape(len(tf.vertices), -1)
    np.testing.assert_array_equal(t[:, :16], tf.transfer)


#: a point sun alone: the split relights it in closed form through the maps with nothing left in SH, so the
#: relit radiance has no Monte-Carlo noise and a map-only reference is exact up to the map's resolution
SUN = "directional:elev=30:az=120"  # its shadow falls towards the camera
MAPS = dict(BAKE, visibility=40)


@pytest.fixture(scope="module")
def sun_refined():
    from prtbake.scenes import resolve_probe

    m = box_on_floor()
    lit = resolve_probe(SUN, n_bands=4, window="none")
    return m, lit, refine_bake(m, tol=0.1, max_vertices=600, lighting=lit, bake_kwargs=dict(MAPS, workers=2))


def test_refinement_carries_visibility_maps(tmp_path, sun_refined):
    """Every vertex of the refined mesh has its own map: the input's from the input's bake, the added ones'
    the same bytes as a bake of the refined mesh with the input's vertices skipped; the files keep them."""
    import dataclasses

    from prtbake.bake import bake

    m, _, tf = sun_refined
    r = tf.meta["refine"]
    assert r["added"] > 0 and "visibility maps" in r["metric"]
    assert tf.visibility.bits.shape == (len(tf.vertices), 200) and tf.meta["visibility"]["res"] == 40
    np.testing.assert_array_equal(tf.visibility.bits[: m.n_vertices], bake(m, **MAPS).visibility.bits)
    refined = Mesh.from_arrays(tf.vertices, tf.faces, tf.normals)
    refined = dataclasses.replace(refined, orphan=refined.orphan | (np.arange(len(tf.vertices)) < m.n_vertices))
    direct = bake(refined, **dict(MAPS, workers=1))
    assert direct.visibility.bits[m.n_vertices:].tobytes() == tf.visibility.bits[m.n_vertices:].tobytes()
    assert direct.transfer[m.n_vertices:].tobytes() == tf.transfer[m.n_vertices:].tobytes()
    for suffix in (".npz", ".glb"):
        back = load_transfer(save_transfer(tmp_path / f"r{suffix}", tf))
        np.testing.assert_array_equal(back.visibility.bits, tf.visibility.bits)


def test_maps_leave_the_sh_metric_refinement_unchanged():
    """Without a compact light the miss stays the SH one: baking maps along changes no vertex and no bit of
    the transfer (the candidates' first half bakes maps, which traces no extra Monte-Carlo rays)."""
    from prtbake.scenes import resolve_probe

    m = box_on_floor()
    lit = resolve_probe("procedural:sky", n_bands=4, window="none", height=64)
    kw = dict(tol=0.15, max_vertices=200, max_passes=2)
    a = refine_bake(m, light=lit.coeffs, bake_kwargs=dict(BAKE, workers=2), **kw)
    b = refine_bake(m, lighting=lit, bake_kwargs=dict(MAPS, workers=2), **kw)
    assert a.vertices.tobytes() == b.vertices.tobytes() and a.transfer.tobytes() == b.transfer.tobytes()
    assert b.visibility is not None and "visibility maps" not in b.meta["refine"]["metric"]


def test_split_refinement_sharpens_the_sun_shadow(sun_refined):
    """The sun's shadow edge between the floor's vertices: the refined bake's split render is closer to the
    same relighting of uniform subdivision x256 (every edge as short as refinement's 4 passes make its
    shortest) than the input's, and closer than SH-metric refinement gets with as many vertices."""
    from prtbake.bake import bake
    from prtbake.render import frame_mesh
    from prtbake.study.surface import render_transfer

    m, lit, tf = sun_refined
    cam = frame_mesh(m.vertices, width=64, height=48)
    ref = render_transfer(bake(subdivide(m, 4), **dict(MAPS, workers=2)), lit, cam)
    mask = ref.sum(axis=2) > 0

    def err(t):
        d = render_transfer(t, lit, cam)
        return float(np.sqrt(np.mean((d - ref)[mask] ** 2) / np.mean(ref[mask] ** 2)))

    e_in = err(bake(m, **MAPS))
    sh = refine_bake(m, tol=0.1, max_vertices=600, light=lit.coeffs, bake_kwargs=dict(MAPS, workers=2))
    e_sh, e_split = err(sh), err(tf)
    # measured: input 0.226, SH-metric refinement 0.182 (53 vertices), split refinement 0.065 (55): the
    # point sun leaves nothing in SH, so no Monte-Carlo term reaches this radiance and only other machines'
    # float kernels (~1e-6) move these figures; the margins are the factors the split must win by
    assert e_split < 0.5 * e_in and e_split < 0.6 * e_sh, (e_in, e_sh, e_split)


def test_texture_route_refines_with_its_texture(tmp_path):
    """``albedo="texture"``: new vertices get texture coordinates on their edge, so the texture a pixel
    shows is unchanged by the split (the same image of unit radiance), and the files keep the texturing."""
    from prtbake.raycast import RayScene
    from prtbake.render import frame_mesh, render
    from prtbake.scenes import resolve_probe
    from prtbake.study.texture import checker_box

    m = checker_box()
    lit = resolve_probe("procedural:sky", n_bands=4, window="none", height=64)
    tf = refine_bake(m, tol=0.1, max_vertices=300, lighting=lit, bake_kwargs=dict(BAKE, albedo="texture", workers=2))
    assert tf.meta["refine"]["added"] > 0 and tf.meta["albedo"] == "texture"
    assert tf.texturing.n_vertices == len(tf.vertices)
    cam = frame_mesh(m.vertices, width=64, height=48)
    ones_in, ones_ref = np.ones((m.n_vertices, 3)), np.ones((len(tf.vertices), 3))
    a = render(RayScene(m.vertices, m.faces), m.faces, ones_in, cam, texturing=m.texturing)
    b = render(RayScene(tf.vertices, tf.faces), tf.faces, ones_ref, cam, texturing=tf.texturing)
    # a pixel's st is interpolated over the parent face or over a child whose corners are its edge midpoints,
    # with Embree's float32 barycentrics of a different triangle (~1e-7 relative, times the face's st span of
    # up to 2: ~2e-7 in st); the checker's steepest bilinear slope is 0.7 of linear albedo per texel, 8 texels
    # per unit st: ~1e-6 (measured at most 2.9e-6), so 1e-5 holds on any machine and a wrong st fails by ~0.1
    np.testing.assert_allclose(a, b, rtol=0, atol=1e-5)
    for suffix in (".npz", ".glb"):
        back = load_transfer(save_transfer(tmp_path / f"t{suffix}", tf))
        assert back.textured and back.texturing.n_vertices == len(tf.vertices)
        np.testing.assert_allclose(back.texturing.st, tf.texturing.st, rtol=0, atol=1e-6)


def _box_obj(path, uv=False):
    """box_on_floor as an OBJ (with per-vertex UVs: the floor's quad over [0, 2]², each box face over [0, 1]²)."""
    m = box_on_floor()
    corners = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0], [0.0, 1.0]])
    st = np.concatenate([corners * (2.0 if q == 0 else 1.0) for q in range(m.n_vertices // 4)])
    lines = [f"v {x} {y} {z}" for x, y, z in m.vertices.tolist()]
    lines += [f"vn {x} {y} {z}" for x, y, z in m.normals.tolist()]
    if uv:
        lines += [f"vt {s} {t}" for s, t in st.tolist()]
        lines += [f"f {a + 1}/{a + 1}/{a + 1} {b + 1}/{b + 1}/{b + 1} {c + 1}/{c + 1}/{c + 1}" for a, b, c in m.faces]
    else:
        lines += [f"f {a + 1}//{a + 1} {b + 1}//{b + 1} {c + 1}//{c + 1}" for a, b, c in m.faces]
    path.write_text("\n".join(lines) + "\n")
    return path


def test_cli_refines_with_maps_and_with_a_texture(tmp_path, capsys):
    from PIL import Image

    obj = _box_obj(tmp_path / "box.obj")
    out = tmp_path / "v.npz"
    assert main(["bake", str(obj), "-o", str(out), "--refine", "auto", "--visibility", "16", "--probe", SUN,
                 "--tol", "0.1", "--bands", "4", "--samples", "64", "--quiet"]) == 0
    tf = load_transfer(out)
    assert tf.meta["refine"]["added"] > 0 and tf.visibility.n_vertices == len(tf.vertices)
    assert "visibility maps" in tf.meta["refine"]["metric"] and tf.meta["lights"]
    assert main(["render", str(out), "--probe", SUN, "--size", "32x24", "-o", str(tmp_path / "v.png")]) == 0
    tex_obj = _box_obj(tmp_path / "tbox.obj", uv=True)
    yy, xx = np.mgrid[0:8, 0:8]
    Image.fromarray(np.where(((xx + yy) % 2 == 0)[..., None], 220, 40).astype(np.uint8).repeat(3, axis=2)).save(
        tmp_path / "checker.png")
    out_t = tmp_path / "t.glb"
    assert main(["bake", str(tex_obj), "--texture", str(tmp_path / "checker.png"), "-o", str(out_t), "--albedo",
                 "texture", "--refine", "auto", "--probe", "procedural:sky", "--tol", "0.1", "--bands", "4",
                 "--samples", "64", "--quiet"]) == 0
    tt = load_transfer(out_t)
    assert tt.textured and tt.meta["refine"]["added"] > 0 and tt.texturing.n_vertices == len(tt.vertices)
    assert main(["render", str(out_t), "--probe", "procedural:sky", "--size", "32x24", "-o",
                 str(tmp_path / "t.png")]) == 0


def test_area_weight_spends_fewer_vertices_on_small_faces():
    """weight="area": an edge's miss times sqrt(its faces' area over the input's mean).  The box's faces are
    small beside the floor's two triangles, and an edge across the contact shadow, whose miss keeps its size
    at any length, weighs less after each split: the same tolerance adds fewer vertices there."""
    from prtbake.scenes import resolve_probe

    m = box_on_floor()
    lit = resolve_probe("procedural:sky", n_bands=4, window="none", height=64)
    out = {w: refine_bake(m, tol=0.1, max_vertices=800, lighting=lit, bake_kwargs=dict(BAKE, workers=2), weight=w)
           for w in ("edge", "area")}
    assert [out[w].meta["refine"]["weight"] for w in ("edge", "area")] == ["edge", "area"]
    counts = {}
    for w, tf in out.items():
        new = tf.vertices[m.n_vertices:]
        counts[w] = (len(new), int((new[:, 1] != 0).sum()))  # (added, added off the floor: on the box)
    # measured (seeded bakes): edge 30 added, 2 on the box; area 15 added, none on the box
    assert 0 < counts["area"][0] < counts["edge"][0] and counts["area"][1] <= counts["edge"][1]


def test_study_surface_refuses_an_unknown_weight(tmp_path, capsys):
    assert main(["study", "surface", "--weights", "edge,volume", "-o", str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("prtbake: error:") and len(err.splitlines()) == 1 and "--weights must be" in err, err
