"""load_mesh: every data mesh, OBJ repairs, glTF flattening, normals, albedo, bad input."""

import base64
import json
import os
from pathlib import Path

import numpy as np
import pytest

from prtbake.errors import PrtbakeError
from prtbake.mesh import (CREASE_ANGLE_DEG, DEFAULT_ALBEDO, Mesh, fix_obj_text, load_mesh,
                          srgb_to_linear)

DATA = Path(os.environ.get("PRTBAKE_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))
MESHES = DATA / "meshes"
needs_data = pytest.mark.skipif(not MESHES.is_dir(), reason="../shared/data/meshes is absent")
ALL_MESHES = sorted(p for p in MESHES.rglob("*") if p.suffix.lower() in (".obj", ".ply", ".glb", ".gltf")) \
    if MESHES.is_dir() else []

#: unit normals out of float64 normalisation: a few ulps
UNIT_TOL = 1e-12


@needs_data
@pytest.mark.data
@pytest.mark.parametrize("path", ALL_MESHES, ids=lambda p: p.name)
def test_every_data_mesh_loads_clean(path):
    m = load_mesh(path)
    v = m.n_vertices
    assert v > 0 and len(m.faces) > 0
    assert np.isfinite(m.vertices).all()
    np.testing.assert_allclose(np.linalg.norm(m.normals, axis=1), 1, atol=UNIT_TOL)
    assert m.albedo.shape == (v, 3) and m.albedo.min() >= 0 and m.albedo.max() <= 1
    assert m.faces.min() >= 0 and m.faces.max() < v
    assert m.vertex_node.shape == (v,) and m.vertex_node.max() < len(m.node_names)
    assert (m.vertex_index >= 0).all()


@needs_data
@pytest.mark.data
def test_cornell_relative_indices_match_the_absolute_copy():
    box = MESHES / "cornell_box_mcguire"
    a = load_mesh(box / "CornellBox-Original.obj")
    b = load_mesh(box / "CornellBox-Original.absolute-indices.obj")
    assert a.node_names == b.node_names
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    np.testing.assert_array_equal(a.albedo, b.albedo)
    np.testing.assert_array_equal(a.vertex_index, b.vertex_index)
    assert a.repairs.get("obj_text_rewritten") == 1
    # the room is about 2 units wide with the floor at y = 0 (not collapsed onto the box)
    lo, hi = a.vertices.min(0), a.vertices.max(0)
    np.testing.assert_allclose(lo, [-1.02, 0.0, -1.04], atol=0.01)
    np.testing.assert_allclose(hi, [1.0, 1.99, 0.99], atol=0.01)
    # MTL Kd is read exactly: the floor is 0.725 0.71 0.68, the left wall red
    floor = a.vertex_node == a.node_names.index("floor")
    np.testing.assert_array_equal(a.albedo[floor], np.tile([0.725, 0.71, 0.68], (floor.sum(), 1)))
    assert not a.grey


def test_fix_obj_text_tabs_and_relative_indices(tmp_path):
    rel = "v\t0 0 0\nv 1 0 0\nv 0 1 0\nf -3 -2 -1\nv 0 0 1\nv 1 1 1\nf -5 -2 -1\n"
    absolute = "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nv 0 0 1\nv 1 1 1\nf 1 4 5\n"
    assert fix_obj_text(rel).split() == absolute.split()
    (tmp_path / "rel.obj").write_text(rel)
    (tmp_path / "abs.obj").write_text(absolute)
    a, b = load_mesh(tmp_path / "rel.obj"), load_mesh(tmp_path / "abs.obj")
    np.testing.assert_array_equal(a.vertices, b.vertices)
    np.testing.assert_array_equal(a.faces, b.faces)
    assert len(a.vertices) == 5
    # vt / vn references are made absolute against their own counts
    assert fix_obj_text("v 0 0 0\nvt 0 0\nvt 1 1\nvn 0 0 1\nf -1/-2/-1").splitlines()[-1] == "f 1/1/1"


def test_obj_vertex_index_maps_to_v_records(tmp_path):
    # v record 1 (0-based) is unused: trimesh drops it; the map says where each came from
    (tmp_path / "m.obj").write_text("v 0 0 0\nv 9 9 9\nv 1 0 0\nv 0 1 0\nf 1 3 4\n")
    m = load_mesh(tmp_path / "m.obj")
    assert m.vertex_index.tolist() == [0, 2, 3]


def _write_gltf(path, factor, nodes, normals=None):
    """A one-triangle glTF with its buffer embedded; ``nodes`` is a list of node dicts."""
    pos = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0]], np.float32)
    idx = np.array([0, 1, 2], np.uint32)
    blob = pos.tobytes() + idx.tobytes()
    attrs = {"POSITION": 0}
    views = [{"buffer": 0, "byteOffset": 0, "byteLength": 36}, {"buffer": 0, "byteOffset": 36, "byteLength": 12}]
    accessors = [{"bufferView": 0, "componentType": 5126, "count": 3, "type": "VEC3",
                  "min": [0, 0, 0], "max": [1, 1, 0]},
                 {"bufferView": 1, "componentType": 5125, "count": 3, "type": "SCALAR"}]
    if normals is not None:
        nb = np.asarray(normals, np.float32).tobytes()
        views.append({"buffer": 0, "byteOffset": 48, "byteLength": 36})
        accessors.append({"bufferView": 2, "componentType": 5126, "count": 3, "type": "VEC3"})
        attrs["NORMAL"] = 2
        blob += nb
    tree = {
        "asset": {"version": "2.0"},
        "scene": 0,
        "scenes": [{"nodes": list(range(len(nodes)))}],
        "nodes": [dict(n, mesh=0) for n in nodes],
        "meshes": [{"primitives": [{"attributes": attrs, "indices": 1, "material": 0}]}],
        "materials": [{"name": "paint", "pbrMetallicRoughness": {"baseColorFactor": factor}}],
        "buffers": [{"byteLength": len(blob),
                     "uri": "data:application/octet-stream;base64," + base64.b64encode(blob).decode()}],
        "bufferViews": views,
        "accessors": accessors,
    }
    path.write_text(json.dumps(tree))


def test_gltf_nodes_flattened_with_transforms_and_exact_factor(tmp_path):
    p = tmp_path / "two.gltf"
    _write_gltf(p, [0.01, 0.5, 0.25, 1.0],
                [{"name": "a", "translation": [5, 0, 0]}, {"name": "b", "scale": [-2, 1, 1]}])
    m = load_mesh(p)
    assert m.n_vertices == 6 and len(m.faces) == 2
    assert sorted(m.node_names) == ["a/GLTF", "b/GLTF"]  # node/geometry (trimesh names an unnamed mesh GLTF)
    assert sorted(m.vertex_node.tolist()) == [0, 0, 0, 1, 1, 1]
    assert m.vertex_index.tolist() == [0, 1, 2, 0, 1, 2]
    a = m.vertex_node == m.node_names.index("a/GLTF")
    np.testing.assert_allclose(m.vertices[a], [[5, 0, 0], [6, 0, 0], [5, 1, 0]])
    np.testing.assert_allclose(m.vertices[~a], [[0, 0, 0], [-2, 0, 0], [0, 1, 0]])
    # the mirrored instance keeps facing +z: its winding was flipped back
    for fc in m.faces:
        v = m.vertices[fc]
        assert np.cross(v[1] - v[0], v[2] - v[0])[2] > 0
    np.testing.assert_allclose(m.normals, np.tile([0, 0, 1.0], (6, 1)), atol=UNIT_TOL)
    # baseColorFactor read exactly (trimesh alone quantises it to 1/255)
    np.testing.assert_array_equal(m.albedo, np.tile([0.01, 0.5, 0.25], (6, 1)))


def test_gltf_file_normals_transformed_by_inverse_transpose(tmp_path):
    p = tmp_path / "n.gltf"
    n = np.array([[1, 0, 1], [1, 0, 1], [1, 0, 1]]) / np.sqrt(2)
    _write_gltf(p, [1, 1, 1, 1], [{"scale": [2, 1, 1]}], normals=n)
    m = load_mesh(p)
    expect = np.array([0.5, 0, 1]) / np.linalg.norm([0.5, 0, 1])
    np.testing.assert_allclose(m.normals, np.tile(expect, (3, 1)), atol=1e-6)
    assert m.normals_source == "file"


def _write_ply(path, v, f, normals=None, colors=None):
    props = ["property float x", "property float y", "property float z"]
    if normals is not None:
        props += ["property float nx", "property float ny", "property float nz"]
    if colors is not None:
        props += ["property uchar red", "property uchar green", "property uchar blue"]
    lines = ["ply", "format ascii 1.0", f"element vertex {len(v)}", *props,
             f"element face {len(f)}", "property list uchar int vertex_indices", "end_header"]
    for k in range(len(v)):
        row = list(map(str, v[k]))
        if normals is not None:
            row += list(map(str, normals[k]))
        if colors is not None:
            row += list(map(str, colors[k]))
        lines.append(" ".join(row))
    lines += ["3 " + " ".join(map(str, fc)) for fc in f]
    path.write_text("\n".join(lines) + "\n")


def test_ply_normals_renormalised_and_bad_ones_replaced(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [1, 1, 0]], float)
    f = np.array([[0, 1, 2], [1, 3, 2]])
    n = np.array([[0, 0, 3.0], [0, 0, 0.5], [0, 0, 0], [np.nan, 0, 1]])
    _write_ply(tmp_path / "n.ply", v, f, normals=n)
    m = load_mesh(tmp_path / "n.ply")
    np.testing.assert_allclose(m.normals, np.tile([0, 0, 1.0], (4, 1)), atol=UNIT_TOL)
    assert m.repairs["file_normals_replaced"] == 2
    assert m.normals_source == "file+computed"


def test_ply_vertex_colours_are_decoded_from_srgb_and_orphans_marked(tmp_path):
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [7, 7, 7]], float)
    c = np.array([[255, 128, 0], [10, 20, 30], [0, 0, 0], [1, 2, 3]])
    _write_ply(tmp_path / "c.ply", v, np.array([[0, 1, 2]]), colors=c)
    m = load_mesh(tmp_path / "c.ply", up="z")
    np.testing.assert_allclose(m.albedo, srgb_to_linear(c / 255.0))
    assert m.orphan.tolist() == [False, False, False, True]
    assert m.repairs["orphan_vertices"] == 1
    np.testing.assert_array_equal(m.normals[3], [0, 0, 1])  # the up axis


def test_obj_kd_and_default_albedo(tmp_path):
    (tmp_path / "m.mtl").write_text("newmtl red\nKd 0.6 0.1 0.05\n")
    (tmp_path / "m.obj").write_text("mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nusemtl red\nf 1 2 3\n")
    np.testing.assert_array_equal(load_mesh(tmp_path / "m.obj").albedo, np.tile([0.6, 0.1, 0.05], (3, 1)))
    (tmp_path / "plain.obj").write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\n")
    m = load_mesh(tmp_path / "plain.obj")
    assert m.grey and (m.albedo == DEFAULT_ALBEDO).all()


def test_obj_texture_sampled_and_decoded(tmp_path):
    from PIL import Image

    img = np.zeros((2, 2, 3), np.uint8)
    img[0, 0] = [255, 255, 255]  # top-left texel: UV (0.25, 0.75)
    img[1, 1] = [188, 188, 188]  # bottom-right texel: UV (0.75, 0.25)
    Image.fromarray(img).save(tmp_path / "t.png")
    (tmp_path / "m.mtl").write_text("newmtl tex\nKd 0.5 0.5 0.5\nmap_Kd t.png\n")
    (tmp_path / "m.obj").write_text(
        "mtllib m.mtl\nv 0 0 0\nv 1 0 0\nv 0 1 0\nvt 0.25 0.75\nvt 0.75 0.25\nvt 0.75 0.75\n"
        "usemtl tex\nf 1/1 2/2 3/3\n")
    m = load_mesh(tmp_path / "m.obj")
    np.testing.assert_allclose(m.albedo[:, 0], [0.5, 0.5 * srgb_to_linear(188 / 255), 0.0], atol=1e-12)


def test_area_weighted_normals_of_a_sphere_are_radial():
    import trimesh

    s = trimesh.creation.icosphere(subdivisions=3)
    m = Mesh.from_arrays(s.vertices, s.faces)
    radial = s.vertices / np.linalg.norm(s.vertices, axis=1, keepdims=True)
    assert np.einsum("ij,ij->i", m.normals, radial).min() > np.cos(np.radians(1.0))


def test_seams_are_smoothed_but_creases_stay_hard():
    import trimesh

    # a UV-seam-like split: an icosphere with every vertex duplicated per face
    s = trimesh.creation.icosphere(subdivisions=2)
    v = s.vertices[s.faces].reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    m = Mesh.from_arrays(v, f)
    radial = v / np.linalg.norm(v, axis=1, keepdims=True)
    assert np.einsum("ij,ij->i", m.normals, radial).min() > np.cos(np.radians(2.0))
    # a cube with split faces: every corner keeps its own face's normal
    c = trimesh.creation.box()
    v = c.vertices[c.faces].reshape(-1, 3)
    f = np.arange(len(v)).reshape(-1, 3)
    m = Mesh.from_arrays(v, f)
    fn = np.repeat(c.face_normals, 3, axis=0)
    np.testing.assert_allclose(m.normals, fn, atol=1e-12)
    assert CREASE_ANGLE_DEG < 90


def test_degenerate_faces_kept_and_counted():
    v = np.array([[0, 0, 0], [1, 0, 0], [0, 1, 0], [2, 0, 0]], float)
    f = np.array([[0, 1, 2], [0, 1, 3], [1, 1, 2]])  # collinear and repeated-index faces
    m = Mesh.from_arrays(v, f)
    assert m.repairs["degenerate_faces"] == 2
    assert len(m.faces) == 3
    assert m.orphan.tolist() == [False, False, False, True]


@pytest.mark.parametrize(
    "name,text,match",
    [
        ("empty.obj", "", "no triangles"),
        ("points.obj", "v 0 0 0\nv 1 0 0\n", "no triangles"),
        ("nan.obj", "v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n", "NaN or Inf"),
        ("flat.obj", "v 0 0 0\nv 1 0 0\nv 2 0 0\nf 1 2 3\n", "degenerate"),
        ("mesh.xyz", "1 2 3\n", "unknown mesh format"),
        ("broken.ply", "ply\nformat ascii 1.0\nelement vertex 3\nend_header\n1 2\n", "cannot read mesh"),
    ],
)
def test_bad_files_give_one_clear_error(tmp_path, name, text, match):
    p = tmp_path / name
    p.write_text(text)
    with pytest.raises(PrtbakeError, match=match):
        load_mesh(p)


def test_missing_file_and_bad_arguments(tmp_path):
    with pytest.raises(FileNotFoundError, match="not found"):
        load_mesh(tmp_path / "nope.obj")
    with pytest.raises(ValueError, match="up must be"):
        load_mesh(tmp_path / "nope.obj", up="x")
    with pytest.raises(ValueError, match="albedo must be"):
        Mesh.from_arrays(np.eye(3), [[0, 1, 2]], albedo=1.5)
    with pytest.raises(ValueError, match="normals must have shape"):
        Mesh.from_arrays(np.eye(3), [[0, 1, 2]], normals=np.ones((2, 3)))
    with pytest.raises(TypeError, match="faces must be an integer"):
        Mesh.from_arrays(np.eye(3), [[0.0, 1, 2]])
    with pytest.raises(PrtbakeError, match="outside"):
        Mesh.from_arrays(np.eye(3), [[0, 1, 5]])


def test_gltf_vertex_colours_are_linear(tmp_path):
    import trimesh

    t = trimesh.Trimesh([[0, 0, 0], [1, 0, 0], [0, 1, 0]], [[0, 1, 2]], process=False,
                        vertex_colors=[[255, 0, 0, 255], [0, 128, 0, 255], [0, 0, 64, 255]])
    t.export(tmp_path / "c.glb")
    m = load_mesh(tmp_path / "c.glb")
    np.testing.assert_allclose(m.albedo, np.array([[255, 0, 0], [0, 128, 0], [0, 0, 64]]) / 255.0, atol=1e-12)


_PLAIN_OBJ = """# a tetrahedron with an unused record and two records at one position
v 0 0 0
v 1 0 0
v 9 9 9
v 0 1 0
v 0 0 1
v 1 0 0
f 1 2 4
f 1 4 5
f 1 5 6
f 2 5 4
"""


@pytest.mark.parametrize("text", [_PLAIN_OBJ, _PLAIN_OBJ.replace("\n", "\r\n"),
                                  _PLAIN_OBJ.replace("f 2 5 4", "f -5 -2 -3")])
def test_plain_obj_reads_as_trimesh_does(tmp_path, monkeypatch, text):
    """An OBJ of v and triangle f records only is read without trimesh, to the same arrays trimesh gives
    (negative indices: rewritten, then read by trimesh)."""
    import prtbake.mesh as M

    p = tmp_path / "tet.obj"
    p.write_text(text)
    fast = load_mesh(p)
    monkeypatch.setattr(M, "_plain_obj", lambda *a: None)
    slow = load_mesh(p)
    for k in ("vertices", "faces", "normals", "albedo", "vertex_node", "vertex_index", "orphan"):
        a, b = getattr(fast, k), getattr(slow, k)
        assert a.dtype == b.dtype and np.array_equal(a, b), k
    assert fast.node_names == slow.node_names and fast.repairs == slow.repairs
    assert fast.n_vertices == 5 and fast.vertex_index.tolist() == [0, 1, 3, 4, 1]  # record 3 unused; 6 = 2


@pytest.mark.parametrize("extra", ["vn 0 0 1\n", "vt 0 0\n", "usemtl red\n", "g part\n", "f 1 2 4 5\n",
                                   "v 1 2 3 0.5 0.5 0.5\n"])
def test_other_obj_records_go_to_trimesh(extra):
    from prtbake.mesh import _plain_obj

    assert _plain_obj(_PLAIN_OBJ + extra, Path("x.obj")) is None
    assert _plain_obj(_PLAIN_OBJ, Path("x.obj")) is not None
