"""Clustered PCA: exactness where the model fits, relighting from the compressed form, determinism,
the size picked for a tolerance, the failure regimes, the file and the commands."""

import json

import numpy as np
import pytest

from prtbake.cli import main
from prtbake.compress import (CompressedTransfer, CompressedTransferFile, band_metric, cluster_grid, compress,
                              compress_to_tolerance, compress_transfer_file, default_lights, quantise_weights,
                              relit_error, save_compressed, stored_bytes)
from prtbake.errors import PrtbakeError
from prtbake.relight import BandMismatchWarning, relight, relight_transfer, rotation_matrix
from prtbake.transfer import TransferFile, load_transfer, mesh_hash, save_transfer

#: float32 has a 2⁻²⁴ relative rounding; a stored value is rounded once and a reconstruction sums P + 1
#: rounded terms of at most the row's magnitude: (P + 2) · 2⁻²⁴ ≤ 10 · 6e-8 for P ≤ 8.  The float64
#: k-means/eigenvector arithmetic before the rounding adds ~1e-13.  1e-6 of the largest magnitude holds.
F32_RECON = 1e-6
#: relighting sums m ≤ 48 float32 products (either route): ≤ 48 · 2⁻²⁴ ≈ 3e-6 of Σ|T_i L_i|; 1e-5 holds.
F32_RELIGHT = 1e-5


def _clustered(rng, K=3, P=2, per=40, m=16, spread=10.0):
    """Rows that are exactly K affine P-planes, far apart: CPCA with (K, P) must reproduce them."""
    rows = []
    for k in range(K):
        mu = rng.normal(size=m) * spread
        B = np.linalg.qr(rng.normal(size=(m, P)))[0].T  # (P, m) orthonormal
        rows.append(mu + rng.normal(size=(per, P)) @ B)
    return np.concatenate(rows).astype(np.float32)


def _file(T, rng=None):
    """A TransferFile of a throwaway mesh of len(T) vertices around the transfer T."""
    v = T.shape[0]
    rng = np.random.default_rng(0) if rng is None else rng
    verts = rng.normal(size=(v, 3))
    faces = np.array([[i, (i + 1) % v, (i + 2) % v] for i in range(v - 2)], dtype=np.int64)
    normals = verts / np.linalg.norm(verts, axis=1, keepdims=True)
    nb = int(np.sqrt(T.shape[-1]))
    meta = {"format": "prtbake-transfer", "format_version": 1, "n_bands": nb, "mode": "shadowed", "bounces": 0,
            "samples": 1, "sampler": "sobol", "seed": 0, "up": "y", "sh_convention": "real-noCS-l(l+1)+m",
            "prtbake_version": "test", "mesh_hash": mesh_hash(verts, faces), "source": "test"}
    return TransferFile(transfer=T.astype(np.float32), vertices=verts, faces=faces, normals=normals,
                        albedo=np.full((v, 3), 0.5, np.float32), vertex_node=np.zeros(v, np.int64),
                        vertex_index=np.arange(v, dtype=np.int64), meta=meta)


# ----------------------------------------------------------------------------
# the model
# ----------------------------------------------------------------------------
def test_exact_when_the_transfer_is_k_planes():
    X = _clustered(np.random.default_rng(1))
    ct = compress(X, 3, 2)
    assert ct.n_clusters == 3 and ct.weights.shape == (120, 2) and ct.cluster.dtype == np.uint8
    assert np.abs(ct.decompress() - X).max() <= F32_RECON * np.abs(X).max()
    # the three planes are the three clusters
    assert sorted(np.bincount(ct.cluster).tolist()) == [40, 40, 40]


def test_nested_pca_truncation_is_compressing_with_fewer_vectors():
    X = np.random.default_rng(2).normal(size=(300, 9)).astype(np.float32)
    full = compress(X, 4, 5, refine=0)
    three = compress(X, 4, 3, refine=0)
    t = full.truncated(3)
    for a, b in ((t.cluster, three.cluster), (t.weights, three.weights), (t.means, three.means),
                 (t.basis, three.basis)):
        assert np.array_equal(a, b)


def test_refinement_does_not_increase_the_reconstruction_error():
    X = np.random.default_rng(3).normal(size=(2000, 16)).astype(np.float32)
    e = [float(((compress(X, 8, 3, refine=r).decompress() - X) ** 2).sum()) for r in (0, 8)]
    # each CPCA step (reassign to the best plane, refit) cannot raise the squared error; ≤ rounding
    assert e[1] <= e[0] * (1 + 1e-6)


def test_metric_weighted_basis_still_reconstructs_planes():
    X = _clustered(np.random.default_rng(4), K=2, P=3)
    w = np.linspace(1.0, 0.1, 16)
    ct = compress(X, 2, 3, metric=w)
    assert np.abs(ct.decompress() - X).max() <= F32_RECON * np.abs(X).max() / w.min()


def test_band_metric_is_rotation_invariant_and_normalised():
    L = np.random.default_rng(5).normal(size=(16, 3))
    R = rotation_matrix(40, 25, -10)
    from prtbake.relight import rotate_light

    a, b = band_metric([L]), band_metric([rotate_light(L, R)])
    # the band power is invariant under D(R), orthogonal per band: float64 rounding only
    assert np.abs(a - b).max() < 1e-12 and a.max() == 1.0
    assert band_metric([L], channels=3).shape == (48,)


def test_stored_bytes_counts_ids_weights_means_and_basis():
    ct = compress(np.random.default_rng(6).normal(size=(500, 16)).astype(np.float32), 20, 3)
    assert ct.nbytes == stored_bytes(500, ct.n_clusters, 3, 16)
    assert cluster_grid(1) == [1] and cluster_grid(300)[-1] == 256


@pytest.mark.parametrize("bits", [8, 16])
def test_weight_codes_are_within_half_a_step_and_counted_in_the_bytes(bits):
    rng = np.random.default_rng(21)
    T = rng.normal(size=(600, 16)).astype(np.float32)
    f32 = compress(T, 5, 4)
    q = compress(T, 5, 4, weight_bits=bits)
    assert np.array_equal(q.cluster, f32.cluster) and np.array_equal(q.basis, f32.basis)
    lim = 2 ** (bits - 1) - 1
    step = q.weight_step[q.cluster]
    # the step is the cluster's largest |weight| over the code range, so no code is clipped; rounding to the
    # nearest code moves a weight by at most half a step (plus float32's 2⁻²⁴ of the weight, in the float32
    # step and the one rounding of code × step)
    top = np.zeros((5, 4))
    np.maximum.at(top, f32.cluster.astype(np.intp), np.abs(f32.weights))
    assert np.allclose(q.weight_step, top / lim, rtol=2**-23, atol=0)
    assert (np.abs(q.weights - f32.weights) <= 0.5 * step + 2**-22 * np.abs(f32.weights)).all()
    codes = q.weight_codes()
    assert codes.dtype == (np.int8 if bits == 8 else np.int16) and np.abs(codes.astype(int)).max() == lim
    # every weight is code × step, rounded once to float32
    assert np.array_equal(q.weights, (codes.astype(np.float64) * step).astype(np.float32))
    assert q.nbytes == stored_bytes(600, 5, 4, 16, bits) == 600 + 600 * 4 * bits // 8 + 4 * 5 * 4 + 4 * 5 * 5 * 16
    assert q.nbytes < f32.nbytes
    # nested like the float32 weights (of one clustering: k-means alone): the steps are per basis vector
    q0 = compress(T, 5, 4, weight_bits=bits, refine=0)
    assert np.array_equal(q0.truncated(2).weights, compress(T, 5, 2, weight_bits=bits, refine=0).weights)
    with pytest.raises(ValueError, match="weight_bits"):
        compress(T, 5, 4, weight_bits=12)
    with pytest.raises(ValueError, match="already quantised"):
        quantise_weights(q, 8)


def test_weight_codes_round_trip_through_the_file(tmp_path):
    rng = np.random.default_rng(22)
    tf = _file(rng.normal(size=(80, 3, 16)))
    for bits, dtype in ((8, np.int8), (16, np.int16), (32, np.float32)):
        ctf, _ = compress_transfer_file(tf, clusters=4, pca=3, weight_bits=bits)
        p = tmp_path / f"c{bits}.npz"
        save_compressed(p, ctf)
        with np.load(p) as z:
            assert z["cpca_weights"].dtype == dtype and ("cpca_weight_step" in z.files) == (bits < 32)
        back = load_transfer(p)
        assert back.transfer.weight_bits == bits and back.meta["compression"]["weight_bits"] == bits
        # the loaded weights are the same float32 values: the same relight, bit for bit
        assert np.array_equal(back.transfer.weights, ctf.transfer.weights)
        L = rng.normal(size=(16, 3))
        assert np.array_equal(back.relight(L), ctf.transfer.relight(L))
        assert ctf.meta["compression"]["stored_bytes"] == ctf.transfer.nbytes
    # a step array that does not fit the clusters is refused, naming it
    with np.load(tmp_path / "c16.npz") as z:
        d = dict(z)
    d["cpca_weight_step"] = d["cpca_weight_step"][:, :1].copy()
    np.savez(tmp_path / "bad.npz", **d)
    with pytest.raises(PrtbakeError, match="cpca_weight_step"):
        load_transfer(tmp_path / "bad.npz")


@pytest.mark.parametrize("bits, pca", [(8, 6), (16, 6), (32, 6), (16, 0)])
def test_glb_carries_the_compressed_form_and_loads_back(tmp_path, bits, pca):
    import trimesh

    rng = np.random.default_rng(25)
    tf = _file(rng.normal(size=(90, 3, 16)))
    ctf, _ = compress_transfer_file(tf, clusters=5, pca=pca, weight_bits=bits)
    p = tmp_path / "c.glb"
    save_compressed(p, ctf)
    # what another glTF reader sees: the attributes, and the per-cluster buffer beside the meta
    prim = trimesh.load(p, process=False, force="scene")
    attrs = list(prim.geometry.values())[0].vertex_attributes
    assert {"_CPCA_CLUSTER", "_CPCA_SCALE", "_ALBEDO"} <= set(attrs)
    if pca:
        assert {"_CPCA_WEIGHTS0", "_CPCA_WEIGHTS1"} <= set(attrs)
        assert attrs["_CPCA_WEIGHTS0"].dtype == {8: np.int8, 16: np.int16, 32: np.float32}[bits]
    assert "prtbake_cpca" in prim.metadata
    back = load_transfer(p)
    assert isinstance(back, CompressedTransferFile)
    a, b = back.compressed, ctf.compressed
    for name in ("cluster", "weights", "means", "basis", "scale"):
        assert np.array_equal(getattr(a, name), getattr(b, name)), name
    assert a.cluster.dtype == b.cluster.dtype and a.nbytes == b.nbytes and a.weight_bits == bits
    # positions are float32 in a glb (as a transfer .glb): the relight does not depend on them
    L = rng.normal(size=(16, 3))
    assert np.array_equal(relight_transfer(back, L, up="y"), b.relight(L))
    assert np.allclose(back.vertices, ctf.vertices, rtol=2**-23, atol=0)


def test_bench_compress_times_a_real_file_against_its_decompression(tmp_path, capsys):
    rng = np.random.default_rng(26)
    tf = _file(rng.normal(size=(200, 3, 16)))
    ctf, _ = compress_transfer_file(tf, clusters=4, pca=3)
    p = tmp_path / "c.glb"
    save_compressed(p, ctf)
    assert main(["bench", "compress", "--transfer", str(p), "--repeats", "1", "--batch", "2"]) == 0
    said = capsys.readouterr().out
    assert "200 vertices, (200, 3, 16), 4 clusters x 3 pca, 16-bit weights" in said
    assert "single-rotation speed-up, numpy:" in said and "batch of 2, numpy" in said
    save_transfer(tmp_path / "plain.npz", tf)
    assert main(["bench", "compress", "--transfer", str(tmp_path / "plain.npz"), "--repeats", "1"]) == 2
    assert "not a compressed transfer" in capsys.readouterr().err


def test_sorted_vertices_relight_without_a_gather_and_the_same_values(tmp_path, capsys):
    rng = np.random.default_rng(27)
    tf = _file(rng.normal(size=(150, 3, 16)))
    src = tmp_path / "t.npz"
    save_transfer(src, tf)
    plain, _ = compress_transfer_file(tf, clusters=6, pca=3)
    assert main(["compress", str(src), "-o", str(tmp_path / "s.npz"), "--clusters", "6", "--pca", "3",
                 "--sort-vertices"]) == 0
    capsys.readouterr()
    for suffix in ("npz", "glb"):
        if suffix == "glb":
            save_compressed(tmp_path / "s.glb", load_transfer(tmp_path / "s.npz"))
        s = load_transfer(tmp_path / f"s.{suffix}")
        order = np.argsort(plain.compressed.cluster, kind="stable")
        assert (np.diff(s.compressed.cluster.astype(int)) >= 0).all()
        assert s.compressed._order()[0] is None  # relit straight into vertex order
        # the same surface: every triangle has the same corners, the same vertex map to the source
        assert np.allclose(s.vertices[s.faces], plain.vertices[plain.faces], rtol=2**-23, atol=0)
        assert np.array_equal(s.vertex_index, plain.vertex_index[order])
        assert s.meta["compression"]["vertex_order"] == "cluster"
        assert s.meta["compression"]["source_mesh_hash"] == plain.meta["mesh_hash"] != s.meta["mesh_hash"]
        # the same products in the same order, written in place instead of gathered: the same bytes
        L = rng.normal(size=(16, 3))
        R = rotation_matrix(20, 30, 40)
        assert np.array_equal(s.relight(L, R), plain.relight(L, R)[order])


def test_tolerance_chooses_among_weight_widths():
    X = _clustered(np.random.default_rng(23), K=4, P=2, per=200)
    X += np.random.default_rng(24).normal(size=X.shape).astype(np.float32) * 1e-3
    choice = compress_to_tolerance(X, 0.01, default_lights(4), weight_bits=(8, 16))
    assert choice.met and choice.error <= 0.01
    assert {g[6] for g in choice.grid} == {8, 16}
    refined = [g for g in choice.grid if g[5]]
    assert choice.bytes == min(g[3] for g in refined if g[4] <= 0.01)
    # at 1 % the 8-bit codes (steps of 1/127 of a cluster's largest weight) are good enough and smaller
    assert choice.compressed.weight_bits == 8


# ----------------------------------------------------------------------------
# relighting from the compressed form
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("coloured", [False, True])
def test_relight_from_the_compressed_form_is_relighting_its_decompression(coloured):
    rng = np.random.default_rng(7)
    T = rng.normal(size=(400, 3, 16) if coloured else (400, 16)).astype(np.float32)
    ct = compress(T, 6, 4)
    D = ct.decompress()
    L = rng.normal(size=(16, 3))
    R = rotation_matrix(30, 20, 10)
    Rs = np.stack([rotation_matrix(45 * k, 10, 0) for k in range(3)])
    scale = np.abs(D).reshape(400, -1).sum(axis=1).max() * np.abs(L).max()
    for args in ((L,), (L, R)):
        got = ct.relight(*args)
        assert got.shape == (400, 3) and got.dtype == np.float32
        assert np.abs(got - relight(D, *args)).max() <= F32_RELIGHT * scale
    got = ct.relight(L, Rs)
    assert got.shape == (3, 400, 3)
    assert np.abs(got - relight(D, L, Rs)).max() <= F32_RELIGHT * scale


def test_band_mismatch_is_handled_like_an_uncompressed_transfer():
    rng = np.random.default_rng(8)
    T = rng.normal(size=(200, 9)).astype(np.float32)
    ct = compress(T, 4, 3)
    L = rng.normal(size=(16, 3))
    with pytest.warns(BandMismatchWarning):
        a = ct.relight(L)
    with pytest.warns(BandMismatchWarning):
        b = relight(ct.decompress(), L)
    assert np.abs(a - b).max() <= F32_RELIGHT * np.abs(T).sum(axis=1).max() * np.abs(L).max()
    with pytest.raises(PrtbakeError):
        ct.relight(L, on_mismatch="raise")


# ----------------------------------------------------------------------------
# determinism
# ----------------------------------------------------------------------------
def test_same_bytes_for_any_blas_thread_count_and_repeat():
    from threadpoolctl import threadpool_limits

    X = np.random.default_rng(9).normal(size=(3000, 3, 16)).astype(np.float32)
    outs = []
    for n in (1, 2, 1):
        with threadpool_limits(limits=n, user_api="blas"):
            outs.append(compress(X, 12, 4, seed=3))
    for o in outs[1:]:
        for name in ("cluster", "weights", "means", "basis"):
            assert getattr(o, name).tobytes() == getattr(outs[0], name).tobytes()


def test_the_seed_changes_the_clustering():
    X = np.random.default_rng(10).normal(size=(2000, 16)).astype(np.float32)
    a, b = compress(X, 16, 2, seed=0), compress(X, 16, 2, seed=1)
    assert not np.array_equal(a.cluster, b.cluster)


# ----------------------------------------------------------------------------
# failure regimes
# ----------------------------------------------------------------------------
def test_more_clusters_than_vertices_is_one_exact_cluster_per_distinct_vector():
    X = np.random.default_rng(11).normal(size=(5, 16)).astype(np.float32)
    notes = []
    ct = compress(X, 10, 2, notes=notes)
    assert ct.n_clusters == 5 and "only 5 distinct" in notes[0]
    assert np.array_equal(ct.decompress(), X)  # each vertex is its own mean, stored exactly
    assert not ct.basis.any() and not ct.weights.any()


def test_a_cluster_of_identical_vertices_is_its_mean_alone():
    rng = np.random.default_rng(12)
    same = np.repeat(rng.normal(size=(1, 16)) + 50.0, 30, axis=0)
    other = rng.normal(size=(30, 16))
    X = np.concatenate([same, other]).astype(np.float32)
    ct = compress(X, 2, 3)
    k = int(ct.cluster[0])
    assert (ct.cluster[:30] == k).all() and (ct.cluster[30:] != k).all()
    assert not ct.basis[k].any() and not ct.weights[:30].any()  # no direction of zero variance is kept
    assert np.array_equal(ct.decompress()[:30], X[:30])
    assert np.isfinite(ct.basis).all()


def test_nan_rows_are_refused_naming_the_vertex(tmp_path):
    X = np.random.default_rng(13).normal(size=(20, 16)).astype(np.float32)
    X[7, 3] = np.nan
    X[12, 0] = np.inf
    with pytest.raises(PrtbakeError, match=r"vertex 7 \(and 1 more\)"):
        compress(X, 2, 2)
    with pytest.raises(PrtbakeError, match="vertex 7"):
        compress_to_tolerance(X, 0.1, [np.eye(16, 3)])
    # a file holding one is refused on load, naming it too
    tf = _file(np.nan_to_num(X))
    p = tmp_path / "t.npz"
    save_transfer(p, tf)
    with np.load(p) as z:
        d = dict(z)
    d["transfer"][7, 3] = np.nan
    np.savez(p, **d)
    with pytest.raises(PrtbakeError, match="transfer of vertex 7 holds NaN"):
        load_transfer(p)


def test_an_unreachable_tolerance_says_what_was_reached():
    X = np.random.default_rng(14).normal(size=(300, 16)).astype(np.float32)
    lights = default_lights(4)
    choice = compress_to_tolerance(X, 1e-9, lights)
    assert not choice.met
    assert "reaches --tol 1e-09" in choice.note and f"{choice.error:.3g}" in choice.note
    assert choice.bytes < X.nbytes and choice.error == min(g[4] for g in choice.grid if g[5])


def test_tolerance_picks_the_smallest_measured_size_that_meets_it():
    X = _clustered(np.random.default_rng(15), K=4, P=2, per=200)
    X += np.random.default_rng(16).normal(size=X.shape).astype(np.float32) * 1e-3
    lights = default_lights(4)
    choice = compress_to_tolerance(X, 0.01, lights)
    assert choice.met and choice.error <= 0.01
    refined = [g for g in choice.grid if g[5]]
    assert choice.bytes == min(g[3] for g in refined if g[4] <= 0.01)
    # every size below the choice measured above the tolerance, k-means-only or refined
    assert all(g[4] > 0.01 for g in choice.grid if g[3] < choice.bytes)
    # 4 planes with noise 1e-3: 4 clusters of 2 vectors suffice, and anything smaller does not
    assert (choice.compressed.n_clusters, choice.pca) == (4, 2)


# ----------------------------------------------------------------------------
# the file, relight_transfer and the commands
# ----------------------------------------------------------------------------
def test_file_round_trip_and_relight_transfer(tmp_path):
    rng = np.random.default_rng(17)
    tf = _file(rng.normal(size=(60, 3, 16)))
    ctf, notes = compress_transfer_file(tf, clusters=4, pca=3)
    assert notes == [] and ctf.meta["compression"]["clusters"] == 4
    p = tmp_path / "c.npz"
    save_compressed(p, ctf)
    back = load_transfer(p)
    assert isinstance(back, CompressedTransferFile) and isinstance(back.transfer, CompressedTransfer)
    assert back.coloured and back.transfer.shape == (60, 3, 16)
    L = rng.normal(size=(16, 3))
    assert np.array_equal(relight_transfer(back, L, up="y"), ctf.transfer.relight(L))
    with pytest.raises(PrtbakeError, match="already compressed"):
        compress_transfer_file(back, clusters=2, pca=1)


def test_corrupt_compressed_file_is_refused(tmp_path):
    tf = _file(np.random.default_rng(18).normal(size=(30, 9)))
    ctf, _ = compress_transfer_file(tf, clusters=3, pca=2)
    p = tmp_path / "c.npz"
    save_compressed(p, ctf)
    with np.load(p) as z:
        d = dict(z)
    d["cpca_cluster"] = d["cpca_cluster"].copy()
    d["cpca_cluster"][0] = 9
    np.savez(p, **d)
    with pytest.raises(PrtbakeError, match="cluster id 9 is out of range"):
        load_transfer(p)


def test_compress_command_and_relight_render_read_the_result(tmp_path, capsys):
    rng = np.random.default_rng(19)
    T = _clustered(rng, K=2, P=2, per=50, m=16, spread=1.0)
    src, out = tmp_path / "t.npz", tmp_path / "t.cpca.npz"
    save_transfer(src, _file(T))
    # float32 weights: the planes are exact, float32 rounding only
    assert main(["compress", str(src), "-o", str(out), "--clusters", "2", "--pca", "2", "--weight-bits", "32"]) == 0
    said = capsys.readouterr().out
    assert "2 clusters x 2 pca (32-bit weights)" in said and "relit error" in said
    meta = json.loads(str(np.load(out)["meta"]))
    assert meta["compression"]["tol"] is None and meta["compression"]["relit_error"] < 1e-5
    # the default 16-bit codes move each weight by at most half a step, max |w| / 32767 / 2 = 1.5e-5 of the
    # cluster's largest weight: with weights of the order of the means here, a relit error of a few 1e-5
    out16 = tmp_path / "t16.npz"
    assert main(["compress", str(src), "-o", str(out16), "--clusters", "2", "--pca", "2"]) == 0
    assert "(16-bit weights)" in capsys.readouterr().out
    meta16 = json.loads(str(np.load(out16)["meta"]))["compression"]
    assert meta16["weight_bits"] == 16 and 0 < meta16["relit_error"] < 1e-4
    assert np.load(out16)["cpca_weights"].dtype == np.int16
    r1, r2 = tmp_path / "r1.npz", tmp_path / "r2.npz"
    assert main(["relight", str(src), "--probe", "sun-sky", "-o", str(r1), "--rotate", "30"]) == 0
    assert main(["relight", str(out), "--probe", "sun-sky", "-o", str(r2), "--rotate", "30"]) == 0
    a, b = np.load(r1)["radiance"], np.load(r2)["radiance"]
    assert relit_error(a, b) < 1e-5  # the planes are exact: float32 rounding only
    img = tmp_path / "c.png"
    assert main(["render", str(out), "--probe", "sun-sky", "-o", str(img), "--size", "32x24"]) == 0
    assert img.is_file()
    # --tol with the note when it cannot be met
    out2 = tmp_path / "tol.npz"
    assert main(["compress", str(src), "-o", str(out2), "--tol", "1e-12"]) == 0
    err = capsys.readouterr().err
    assert "prtbake: note: no clusters × pca smaller than the uncompressed transfer reaches --tol 1e-12" in err
    assert json.loads(str(np.load(out2)["meta"]))["compression"]["tol_met"] is False


@pytest.mark.parametrize("argv, message", [
    (["--clusters", "2"], "--clusters and --pca go together"),
    (["--tol", "0.1", "--clusters", "2", "--pca", "1"], "not both"),
    ([], "give --clusters K --pca P, or --tol T"),
    (["--tol", "-1"], "--tol must be a positive number"),
    (["--clusters", "0", "--pca", "1"], "--clusters must be >= 1"),
    (["--clusters", "2", "--pca", "17"], "--pca 17 is more than the 16 values"),
    (["--clusters", "2", "--pca", "1", "--weight-bits", "12"], "--weight-bits must be 8, 16 or 32"),
])
def test_compress_command_errors_are_one_line(tmp_path, capsys, argv, message):
    src, out = tmp_path / "t.npz", tmp_path / "o.npz"
    save_transfer(src, _file(np.random.default_rng(20).normal(size=(20, 16))))
    assert main(["compress", str(src), "-o", str(out), *argv]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("prtbake: error: ") and message in err and "\n" not in err
    assert not out.exists()


def test_compress_command_refuses_a_bad_output_and_keeps_an_existing_file(tmp_path, capsys):
    src = tmp_path / "t.npz"
    save_transfer(src, _file(np.random.default_rng(21).normal(size=(20, 16))))
    assert main(["compress", str(src), "-o", str(tmp_path / "o.png"), "--clusters", "2", "--pca", "1"]) == 2
    assert "-o must end in .npz or .glb" in capsys.readouterr().err
    once = tmp_path / "once.npz"
    assert main(["compress", str(src), "-o", str(once), "--clusters", "2", "--pca", "1"]) == 0
    assert main(["compress", str(once), "-o", str(tmp_path / "twice.npz"), "--clusters", "2", "--pca", "1"]) == 2
    assert "the transfer is already compressed" in capsys.readouterr().err
    keep = tmp_path / "keep.npz"
    keep.write_bytes(b"old")
    assert main(["compress", str(keep.with_name("missing.npz")), "-o", str(keep), "--clusters", "2",
                 "--pca", "1"]) == 2
    assert keep.read_bytes() == b"old"


def test_view_serves_a_compressed_transfer_as_clusters_weights_and_bases(tmp_path):
    from test_view import _serve_and_interrupt

    src, out = tmp_path / "t.npz", tmp_path / "c.npz"
    save_transfer(src, _file(np.random.default_rng(22).normal(size=(20, 16))))
    assert main(["compress", str(src), "-o", str(out), "--clusters", "2", "--pca", "1"]) == 0
    scene, _, _ = _serve_and_interrupt(["view", str(out), "--probe", "sun-sky", "--no-browser", "--port", "0"])
    c = scene["modes"][0]["compressed"]
    assert (c["clusters"], c["pca"], c["channels"], c["weight_type"], c["id_type"]) == (2, 1, 1, "i16", "u8")


def test_bake_compress_writes_both_forms(tmp_path, capsys):
    from pathlib import Path

    mesh = Path(__file__).resolve().parent.parent / "scenes" / "meshes" / "sphere_on_plane.ply"
    out = tmp_path / "b.npz"
    assert main(["bake", str(mesh), "-o", str(out), "--samples", "16", "--quiet", "--compress", "8,2"]) == 0
    tf, ctf = load_transfer(out), load_transfer(tmp_path / "b.cpca.npz")
    assert isinstance(ctf, CompressedTransferFile) and ctf.meta["compression"]["clusters"] == 8
    assert ctf.meta["mesh_hash"] == tf.meta["mesh_hash"]
    L = default_lights(tf.n_bands)[0]
    # the meta's error is the worst over the default lights, computed by these same float32 routes
    assert 0 < relit_error(relight(tf.transfer, L), ctf.relight(L)) <= ctf.meta["compression"]["relit_error"]
    assert main(["bake", str(mesh), "-o", str(tmp_path / "c.npz"), "--compress", "8"]) == 2
    assert "--compress must be K,P" in capsys.readouterr().err
    assert not (tmp_path / "c.npz").exists()


def test_albedo_factoring_makes_a_textured_coloured_transfer_as_simple_as_its_grey_one():
    rng = np.random.default_rng(23)
    grey = _clustered(rng, K=3, P=2, per=40, m=16)
    albedo = rng.uniform(0.05, 0.9, size=(120, 3))
    albedo[5, 1] = 0.0  # a channel of zero albedo has zero transfer
    T = (albedo.astype(np.float16).astype(np.float32)[:, :, None] * grey[:, None, :]).astype(np.float32)
    plain = compress(T, 3, 2)
    ct = compress(T, 3, 2, albedo=albedo)
    assert ct.scale.dtype == np.float16 and ct.nbytes == plain.nbytes + 6 * 120
    # divided by the (float16) albedo the rows are K planes again: exact up to the float32 rounding of
    # the division and the product (2 more roundings than F32_RECON's count)
    assert np.abs(ct.decompress() - T).max() <= F32_RECON * np.abs(T).max()
    assert np.abs(plain.decompress() - T).max() > 100 * F32_RECON * np.abs(T).max()
    L = rng.normal(size=(16, 3))
    ref = relight(T, L)
    assert relit_error(ref, ct.relight(L)) < F32_RELIGHT
    with pytest.raises(ValueError, match="coloured"):
        compress(grey, 3, 2, albedo=albedo)
    with pytest.raises(ValueError, match="albedo must be"):
        compress(T, 3, 2, albedo=-albedo)


def test_albedo_factored_file_round_trip(tmp_path):
    rng = np.random.default_rng(24)
    tf = _file(rng.normal(size=(40, 3, 9)))
    tf.albedo = rng.uniform(0.1, 0.9, size=(40, 3)).astype(np.float32)
    ctf, _ = compress_transfer_file(tf, clusters=3, pca=2)
    assert ctf.meta["compression"]["albedo_factored"] and ctf.transfer.scale is not None
    p = tmp_path / "c.npz"
    save_compressed(p, ctf)
    back = load_transfer(p)
    assert np.array_equal(back.transfer.scale, ctf.transfer.scale)
    L = rng.normal(size=(9, 3))
    assert np.array_equal(back.relight(L), ctf.relight(L))
    off, _ = compress_transfer_file(tf, clusters=3, pca=2, factor_albedo=False)
    assert off.transfer.scale is None and not off.meta["compression"]["albedo_factored"]


def test_tolerance_search_on_a_subsample_still_measures_its_choice_on_every_vertex(monkeypatch):
    import prtbake.compress as cp

    X = _clustered(np.random.default_rng(31), K=4, P=2, per=200)
    X += np.random.default_rng(32).normal(size=X.shape).astype(np.float32) * 1e-3
    lights = default_lights(4)
    full = compress_to_tolerance(X, 0.01, lights)
    monkeypatch.setattr(cp, "SCREEN_ROWS", 200)  # the first pass sees a quarter of the 800 rows
    sub = compress_to_tolerance(X, 0.01, lights)
    worst = max(relit_error(relight(X, L, on_mismatch="ignore"), sub.compressed.relight(L, on_mismatch="ignore"))
                for L in lights)
    assert sub.met and sub.error == worst <= 0.01
    assert sub.bytes <= 1.1 * full.bytes


def test_a_pruned_search_that_stops_short_falls_back_to_every_size(monkeypatch):
    import prtbake.compress as cp

    X = _clustered(np.random.default_rng(33), K=4, P=2, per=200)
    X += np.random.default_rng(34).normal(size=X.shape).astype(np.float32) * 1e-3
    lights = default_lights(4)
    want = compress_to_tolerance(X, 0.01, lights)
    # a margin that takes every P = 0 for good enough: the pruned pass keeps only sizes that cannot meet 1 %
    monkeypatch.setattr(cp, "SCREEN_MARGIN", 1e-6)
    got = compress_to_tolerance(X, 0.01, lights)
    assert got.met and (got.clusters, got.pca, got.bytes) == (want.clusters, want.pca, want.bytes)
