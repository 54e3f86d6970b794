"""Clustered PCA of glossy transfer matrices: exact where the model fits, L_in relit from the compressed form
equals the decompressed matrices', the file round trip, the render path and the command's errors."""

import json

import numpy as np
import pytest

from prtbake.cli import main
from prtbake.compress import (CompressedTransfer, compress, compress_to_tolerance, compress_transfer_file,
                              matrix_metric, relit_error, save_compressed, turned)
from prtbake.errors import PrtbakeError
from prtbake.glossy import incident_radiance
from prtbake.relight import rotate_light, rotation_matrix
from prtbake.transfer import load_transfer


#: a stored float32 value is rounded once (2⁻²⁴ relative) and a decompressed matrix value sums P + 1 ≤ 4
#: rounded terms of at most the largest magnitude, (P + 2) · 2⁻²⁴ ≈ 4e-7; the float64 k-means and
#: eigenvector arithmetic before the rounding adds ~1e-13.  1e-6 of the largest magnitude holds anywhere.
F32_RECON = 1e-6
#: L_in from either route sums c ≤ 9 float32-rounded products per coefficient (the decompressed matrix's
#: c, or the compressed route's P + 1 float32 projections, each a float64 sum of c products rounded once):
#: ≤ (c + P + 2) · 2⁻²⁴ ≈ 9e-7 of Σ|M_ij L_j| (at most c · max|M| · max|L|); 1e-5 of that bound holds.
F32_RELIGHT = 1e-5


def _matrices(rng, K=3, P=2, per=30, c=9, spread=10.0):
    """(K·per, c, c) matrices that are exactly K affine P-planes of the flattened matrix, far apart."""
    m = c * c
    rows = []
    for _ in range(K):
        mu = rng.normal(size=m) * spread
        B = np.linalg.qr(rng.normal(size=(m, P)))[0].T
        rows.append(mu + rng.normal(size=(per, P)) @ B)
    return np.concatenate(rows).reshape(-1, c, c).astype(np.float32)


def _glossy_file(tmp_path):
    """A small real glossy bake (icosphere, 3 bands) through the CLI: the file compress reads."""
    import trimesh

    obj = tmp_path / "s.obj"
    trimesh.creation.icosphere(subdivisions=2).export(obj)
    out = tmp_path / "g.npz"
    assert main(["bake", str(obj), "-o", str(out), "--mode", "glossy", "--roughness", "0.6", "--bands", "3",
                 "--samples", "16", "--quiet"]) == 0
    return out


def test_exact_when_the_matrices_are_k_planes():
    M = _matrices(np.random.default_rng(3))
    ct = compress(M, 3, 2, matrix=True)
    assert ct.matrix and ct.shape == M.shape and ct.means.shape == (3, 81) and ct.basis.shape == (3, 2, 81)
    assert sorted(np.bincount(ct.cluster).tolist()) == [30, 30, 30]
    assert np.abs(ct.decompress() - M).max() <= F32_RECON * np.abs(M).max()
    # a metric (the lights' band power per column) changes the coordinates, not an exact fit
    lights = turned(np.random.default_rng(4).normal(size=(9, 3)), 3, 0)
    ctm = compress(M, 3, 2, matrix=True, metric=matrix_metric(lights))
    assert np.abs(ctm.decompress() - M).max() <= F32_RECON * np.abs(M).max()


def test_matrix_metric_weights_each_column_by_its_band():
    L = np.zeros((9, 3))
    L[0] = 1.0
    L[4:] = 0.1
    w = matrix_metric([L]).reshape(9, 9)
    # every row alike; column j carries the weight of j's band (band 1 has no power: the 10⁻³ floor)
    assert np.array_equal(w, np.broadcast_to(w[0], (9, 9)))
    assert w[0, 0] == 1.0 and np.allclose(w[0, 1:4], 1e-3) and np.allclose(w[0, 4:], 0.1)


@pytest.mark.parametrize("rotated", [False, True])
def test_compressed_incident_radiance_is_the_decompressed_matrices(rotated):
    rng = np.random.default_rng(5)
    M = rng.normal(size=(200, 9, 9)).astype(np.float32)
    ct = compress(M, 4, 3, matrix=True, weight_bits=16)
    L = rng.normal(size=(16, 3))  # more bands than the matrix: the first 9 are used
    R = rotation_matrix(40, 20, 10) if rotated else None
    got = ct.relight(L, R)
    Lr = L[:9] if R is None else rotate_light(L[:9], R)
    want = incident_radiance(ct.decompress().astype(np.float64), Lr)
    assert got.shape == (200, 9, 3) and got.dtype == np.float32
    bound = 9 * np.abs(M).max() * np.abs(Lr).max()
    assert np.abs(got - want).max() <= F32_RELIGHT * bound
    # a batch of rotations is the same as one at a time
    Rs = np.stack([rotation_matrix(40, 20, 10), rotation_matrix(-70, 5, 0)])
    batch = ct.relight(L, Rs)
    assert batch.shape == (2, 200, 9, 3)
    for k in range(2):
        assert np.abs(batch[k] - ct.relight(L, Rs[k])).max() <= F32_RELIGHT * bound


def test_tolerance_on_low_rank_matrices_finds_an_exact_size():
    M = _matrices(np.random.default_rng(6), K=2, P=2, per=40)
    lights = turned(np.random.default_rng(7).normal(size=(9, 3)), 2, 0)
    ch = compress_to_tolerance(M, 1e-4, lights, metric=matrix_metric(lights), matrix=True)
    assert ch.met and ch.compressed.matrix and ch.error <= 1e-4
    assert ch.bytes < M.nbytes


def test_nan_matrix_rows_are_refused_naming_the_vertex():
    M = np.ones((10, 4, 4), dtype=np.float32)
    M[7, 2, 1] = np.nan
    with pytest.raises(PrtbakeError, match="vertex 7 "):
        compress(M, 2, 1, matrix=True)
    with pytest.raises(ValueError, match=r"\(v, c, c\)"):
        compress(np.ones((10, 3, 4), dtype=np.float32), 2, 1, matrix=True)


def test_glossy_file_compresses_round_trips_and_renders_from_the_compressed_form(tmp_path):
    from prtbake.glossyrender import relight_glossy

    tf = load_transfer(_glossy_file(tmp_path))
    v = len(tf.vertices)
    L = turned(np.random.default_rng(8).normal(size=(9, 3)), 2, 0)
    ctf, notes = compress_transfer_file(tf, clusters=4, pca=3, matrix_clusters=6, matrix_pca=8, lights=L)
    info = ctf.meta["compression"]["matrix"]
    assert (info["clusters"], info["pca"]) == (6, 8) and ctf.matrix.shape == (v, 9, 9)
    out = tmp_path / "g.cpca.npz"
    save_compressed(out, ctf)
    back = load_transfer(out)
    assert isinstance(back.matrix, CompressedTransfer) and back.matrix.matrix
    assert np.array_equal(back.matrix.weights, ctf.matrix.weights)
    R = rotation_matrix(25, -10, 0)
    rel = relight_glossy(back, L[1], R, on_sharp="ignore")
    full = relight_glossy(tf, L[1], R, on_sharp="ignore")
    # the compressed terms are those of the decompressed matrices and vectors (see F32_RELIGHT)
    Lr = rotate_light(L[1], R)
    dec = incident_radiance(back.matrix.decompress().astype(np.float64), Lr)
    assert np.abs(rel.incident - dec).max() <= F32_RELIGHT * 9 * np.abs(tf.matrix).max() * np.abs(Lr).max()
    assert rel.diffuse.shape == full.diffuse.shape == (v, 3)
    # and the compression error is what the meta says, or less, under a light it was measured with
    unturned = relight_glossy(back, L[1], on_sharp="ignore").incident
    assert relit_error(relight_glossy(tf, L[1], on_sharp="ignore").incident, unturned) <= \
        info["relit_error"] * (1 + 1e-6)
    # sorting the vertices by cluster keeps the same values row for row (the products group the rows into
    # other shapes, whose BLAS kernels may round differently: F32_RELIGHT again)
    from prtbake.compress import sort_vertices_by_cluster

    s = sort_vertices_by_cluster(ctf)
    order = np.argsort(ctf.transfer.cluster, kind="stable")
    d = np.abs(s.matrix.relight(Lr) - ctf.matrix.relight(Lr)[order]).max()
    assert d <= F32_RELIGHT * 9 * np.abs(tf.matrix).max() * np.abs(Lr).max()


def test_compress_command_takes_a_glossy_file_and_render_reads_it(tmp_path, capsys):
    src = _glossy_file(tmp_path)
    out = tmp_path / "g.cpca.npz"
    assert main(["compress", str(src), "-o", str(out), "--clusters", "4", "--pca", "2", "--matrix-pca", "6"]) == 0
    text = capsys.readouterr().out
    assert "glossy matrix: 4 clusters x 6 pca" in text
    with np.load(out) as z:
        meta = json.loads(str(z["meta"]))
        assert "transfer_matrix" not in z.files and z["cpcm_basis"].shape == (4, 6, 81)
    assert meta["mode"] == "glossy" and meta["compression"]["matrix"]["pca"] == 6
    assert [p.name for p in tmp_path.iterdir() if p.name.startswith(".") or "tmp" in p.name] == []
    img = tmp_path / "g.exr"
    assert main(["render", str(out), "--probe", "procedural:sky", "-o", str(img), "--size", "24x18"]) == 0
    assert img.exists()


@pytest.mark.parametrize("argv, message", [
    (["--clusters", "2", "--pca", "1", "--matrix-pca", "82"], "--matrix-pca must be between 0 and the 81"),
    (["--clusters", "2", "--pca", "1", "--matrix-clusters", "0"], "--matrix-clusters must be >= 1"),
    (["--tol", "0.1", "--matrix-pca", "3"], "either --tol T or --matrix-clusters/--matrix-pca"),
])
def test_compress_command_glossy_errors_are_one_line(tmp_path, capsys, argv, message):
    src, out = _glossy_file(tmp_path), tmp_path / "o.npz"
    assert main(["compress", str(src), "-o", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("prtbake: error: ") and message in err and "\n" not in err
    assert not out.exists()


@pytest.mark.parametrize("bits", ["8", "32"])
def test_compressed_glossy_glb_loads_back_the_same_matrices_and_relight(tmp_path, capsys, bits):
    src = _glossy_file(tmp_path)
    npz, glb = tmp_path / "o.npz", tmp_path / "o.glb"
    for out in (npz, glb):
        assert main(["compress", str(src), "-o", str(out), "--clusters", "2", "--pca", "3", "--matrix-clusters", "3",
                     "--matrix-pca", "5", "--weight-bits", bits]) == 0
    capsys.readouterr()
    a, b = load_transfer(npz), load_transfer(glb)
    assert b.meta["glb_layout"]["cpcm"]["weights"] == ["_CPCM_WEIGHTS0", "_CPCM_WEIGHTS1"]
    for x, y in ((a.compressed, b.compressed), (a.matrix, b.matrix)):
        assert np.array_equal(x.cluster, y.cluster) and np.array_equal(x.weights, y.weights)
        assert np.array_equal(x.means, y.means) and np.array_equal(x.basis, y.basis)
        assert x.weight_bits == y.weight_bits and x.matrix == y.matrix
    L = np.random.default_rng(5).normal(size=(9, 3))
    # the same float32 arrays in both files: the same relight, bit for bit
    assert np.array_equal(a.matrix.relight(L), b.matrix.relight(L))


def test_compress_command_matrix_flags_need_glossy(tmp_path, capsys):
    src = _glossy_file(tmp_path)
    tf = load_transfer(src)
    from prtbake.transfer import save_transfer

    plain = tmp_path / "plain.npz"
    meta = {**tf.meta, "mode": "shadowed"}
    meta.pop("glossy", None)
    save_transfer(plain, type(tf)(transfer=tf.transfer, vertices=tf.vertices, faces=tf.faces, normals=tf.normals,
                                  albedo=tf.albedo, vertex_node=tf.vertex_node, vertex_index=tf.vertex_index,
                                  meta=meta))
    out = tmp_path / "o.npz"
    assert main(["compress", str(plain), "-o", str(out), "--clusters", "2", "--pca", "1", "--matrix-pca", "2"]) == 2
    assert "take a glossy transfer" in capsys.readouterr().err
    assert not out.exists()


def test_a_compressed_glossy_file_without_its_matrix_is_refused(tmp_path):
    tf = load_transfer(_glossy_file(tmp_path))
    ctf, _ = compress_transfer_file(tf, clusters=2, pca=1, lights=turned(np.eye(9, 3), 1))
    out = tmp_path / "g.cpca.npz"
    save_compressed(out, ctf)
    with np.load(out) as z:
        arrays = {k: z[k] for k in z.files if not k.startswith("cpcm_")}
    broken = tmp_path / "broken.npz"
    np.savez(broken, **arrays)
    with pytest.raises(PrtbakeError, match="without its compressed matrix"):
        load_transfer(broken)


def test_bake_compress_takes_a_glossy_bake(tmp_path):
    import trimesh

    obj = tmp_path / "s.obj"
    trimesh.creation.icosphere(subdivisions=1).export(obj)
    out = tmp_path / "g.npz"
    assert main(["bake", str(obj), "-o", str(out), "--mode", "glossy", "--roughness", "0.6", "--bands", "3",
                 "--samples", "16", "--quiet", "--compress", "3,2"]) == 0
    ctf = load_transfer(tmp_path / "g.cpca.npz")
    assert ctf.matrix.matrix and ctf.meta["compression"]["matrix"]["clusters"] == 3
    assert load_transfer(out).matrix.shape == ctf.matrix.shape


def test_viewer_glossy_payload_of_a_compressed_file_is_its_decompressed_matrices(tmp_path):
    """The page gets the compressed sections (viewer/cpca.py's layout), not whole matrices: decoded as the
    page decodes them, they give the file's decompressed matrices, and the normals and F0 follow them."""
    from prtbake.viewer.server import _glossy_payload

    tf = load_transfer(_glossy_file(tmp_path))
    ctf, _ = compress_transfer_file(tf, clusters=2, pca=1, matrix_pca=4, lights=turned(np.eye(9, 3), 1))
    rec, (body, _) = _glossy_payload(ctf, 0)
    info = rec["compressed"]
    v, K, P, m = len(tf.vertices), info["clusters"], info["pca"], info["values"]
    assert m == 81 and info["weight_type"] in ("i8", "i16", "f32")
    types = {"u8": "<u1", "u16": "<u2", "u32": "<u4", "i8": "<i1", "i16": "<i2", "f32": "<f4"}
    at = info["offsets"]
    ids = np.frombuffer(body, types[info["id_type"]], v, at["ids"]).astype(np.intp)
    codes = np.frombuffer(body, types[info["weight_type"]], v * P, at["weights"]).reshape(v, P)
    steps = np.frombuffer(body, "<f4", K * P, at["steps"]).reshape(K, P)
    rows = np.frombuffer(body, "<f4", K * (P + 1) * m, at["rows"]).reshape(K, P + 1, m).astype(np.float64)
    w = codes.astype(np.float64) * steps[ids]
    sent = rows[ids, 0] + np.einsum("vp,vpm->vm", w, rows[ids, 1:])
    want = ctf.matrix.decompress().reshape(v, m)
    # the file's weights are code x step rounded to float32 once, the decoded ones are not, and both sums end
    # in one float32 rounding: a few float32 ulps of the largest term of each row's sum
    scale = np.abs(rows[ids, 0]) + np.einsum("vp,vpm->vm", np.abs(w), np.abs(rows[ids, 1:]))
    np.testing.assert_array_less(np.abs(sent - want), 4 * np.finfo(np.float32).eps * scale + 1e-30)
    tail = np.frombuffer(body[-v * 8 * 4:], "<f4").reshape(v, 2, 4)
    np.testing.assert_array_equal(tail[:, 0, :3], np.asarray(ctf.normals, np.float32))
    assert len(body) < v * m * 4