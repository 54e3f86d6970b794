"""The baker against closed forms, its Monte-Carlo normalisation, determinism, files and the CLI."""

import json
import os
from pathlib import Path

import numpy as np
import pytest

from prtbake import sh
from prtbake.bake import AUTO_MAX_BANDS, AUTO_MIN_SAMPLES, AUTO_UNIFORM_CAP, OPEN_NORM, bake, sh_frame_matrix
from prtbake.cli import main
from prtbake.errors import PrtbakeError
from prtbake.mesh import Mesh, load_mesh
from prtbake.transfer import load_transfer, mesh_hash, save_transfer, validate_meta
from tolerances import BANDS_PROBE_OPEN_ATOL, FLOAT32_TRANSFER

trimesh = pytest.importorskip("trimesh")
special = pytest.importorskip("scipy.special")

DATA = Path(os.environ.get("PRTBAKE_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data"))

#: Ramamoorthi & Hanrahan (2001): A_l = 2π/(l+1)… for the clamped cosine,
#: written out here independently of prtbake.sh: A_0 = π, A_1 = 2π/3, A_2 = π/4, A_3 = 0
A_L = np.array([np.pi, 2 * np.pi / 3, np.pi / 4, 0.0])
#: unoccluded sphere, 1024 Owen-scrambled Sobol samples: measured RMS (L2 over
#: 16 coefficients) 3.4e-4 over seeds; a max-abs bound 10× that per coefficient
OPEN_MC_TOL = 3e-3
#: the integrating-sphere identity holds on a polyhedral sphere (icosphere 3)
#: to ~0.3 % on the mean bounce; per vertex MC noise at 256 samples is ~2 %
SPHERE_MEAN_RTOL = 0.01
SPHERE_VERTEX_RTOL = 0.05


def _y_scipy(d, n_bands):
    """Real SH without Condon–Shortley phase from scipy's complex Y (independent of prtbake.sh)."""
    theta = np.arccos(np.clip(d[:, 2], -1, 1))
    phi = np.arctan2(d[:, 1], d[:, 0])
    out = np.zeros((len(d), n_bands * n_bands))
    for l in range(n_bands):
        for m in range(-l, l + 1):
            Y = special.sph_harm_y(l, abs(m), theta, phi)
            if m > 0:
                v = np.sqrt(2) * (-1) ** m * Y.real
            elif m < 0:
                v = np.sqrt(2) * (-1) ** m * Y.imag
            else:
                v = Y.real
            out[:, l * (l + 1) + m] = v
    return out


def _lobe(normals_sh, rho):
    """(ρ/π) A_l y_l^m(n): the unoccluded transfer, from scipy."""
    y = _y_scipy(normals_sh, 4)
    a = np.repeat(A_L, [1, 3, 5, 7])
    return (rho / np.pi) * y * a


def _sphere(subdiv=2, up="z", albedo=None):
    s = trimesh.creation.icosphere(subdivisions=subdiv)
    return Mesh.from_arrays(s.vertices, s.faces, albedo=albedo, up=up)


# ----------------------------------------------------------------------------
# closed forms
# ----------------------------------------------------------------------------
@pytest.mark.parametrize("up", ["z", "y"])
def test_unoccluded_convex_is_the_clamped_cosine_lobe(up):
    m = _sphere(2, up=up, albedo=0.7)
    r = bake(m, n_bands=4, samples=1024, seed=2)
    n_sh = m.normals @ sh_frame_matrix(up).T
    ref = _lobe(n_sh, 0.7)
    assert r.transfer.shape == (m.n_vertices, 16)
    np.testing.assert_allclose(r.transfer, ref, atol=OPEN_MC_TOL)
    # the closed-form unshadowed mode is the same lobe to float32 rounding
    u = bake(m, n_bands=4, mode="unshadowed")
    np.testing.assert_allclose(u.transfer, ref, atol=1e-6)
    if up == "y":  # a normal along +Y_world is the SH pole: only m = 0 terms
        top = np.argmax(m.normals[:, 1])
        assert abs(u.transfer[top, 2]) > 10 * np.abs(u.transfer[top, [1, 3]]).max()


def test_coloured_albedo_gives_per_channel_transfer():
    rho = np.array([0.9, 0.5, 0.1])
    m = _sphere(1, albedo=rho)
    r = bake(m, n_bands=4, samples=512, seed=1)
    g = bake(_sphere(1, albedo=1.0), n_bands=4, samples=512, seed=1)
    assert r.transfer.shape == (m.n_vertices, 3, 16) and r.meta["albedo"] == "coloured"
    np.testing.assert_allclose(r.transfer, g.transfer[:, None, :] * rho[None, :, None], rtol=1e-6, atol=1e-7)


def _well(radius=1.0, depth=1.0, segments=256):
    """A floor disk (centre vertex 0, normal +z) inside a cylinder wall of the given depth, open on top."""
    ang = 2 * np.pi * np.arange(segments) / segments
    ring = np.stack([radius * np.cos(ang), radius * np.sin(ang), np.zeros(segments)], 1)
    top = ring + [0, 0, depth]
    v = np.concatenate([[[0, 0, 0]], ring, top])
    i = np.arange(segments)
    j = (i + 1) % segments
    floor = np.stack([np.zeros(segments, int), 1 + i, 1 + j], 1)
    wall = np.concatenate([np.stack([1 + i, 1 + segments + j, 1 + j], 1),
                           np.stack([1 + i, 1 + segments + i, 1 + segments + j], 1)])
    f = np.concatenate([floor, wall])
    normals = np.zeros_like(v)
    normals[:, 2] = 1.0
    return Mesh.from_arrays(v, f, normals=normals, albedo=0.8, up="z")


def test_shadowed_well_centre_matches_the_visible_cone():
    """The floor centre of a well sees the sky through a cone of half-angle θ₀ = atan(r/h):
    T_l0 = (ρ/π) 2π ∫_{cos θ₀}^1 μ y_l^0(μ) dμ and every m ≠ 0 term vanishes."""
    m = _well(1.0, 1.0)
    mu0 = np.cos(np.arctan(1.0))
    x, w = np.polynomial.legendre.leggauss(8)  # exact for the degree-4 polynomial μ P_l(μ)
    mu = mu0 + (1 - mu0) * (x + 1) / 2
    wm = w * (1 - mu0) / 2
    ref = np.zeros(16)
    for l in range(4):
        pl = special.eval_legendre(l, mu)
        ref[l * (l + 1)] = 0.8 / np.pi * 2 * np.pi * np.sqrt((2 * l + 1) / (4 * np.pi)) * np.sum(wm * mu * pl)
    est = np.array([bake(m, n_bands=4, samples=2048, seed=s).transfer[0] for s in range(4)])
    mean, se = est.mean(0), est.std(0, ddof=1) / 2
    # the 256-gon's inscribed circle is 0.99992 r: its cone differs by ~1e-4 relative
    assert np.all(np.abs(mean - ref) <= 4 * se + 2e-4 + 1e-3 * np.abs(ref)), (mean, ref)
    assert ref[0] == pytest.approx(0.8 * np.sin(np.arctan(1.0)) ** 2 / (2 * np.sqrt(np.pi)))


def _integrating_sphere(rho, subdiv=3, cap_deg=50.0):
    """A unit sphere, faces turned inward, with a polar cap (centroid z > cos cap) removed."""
    s = trimesh.creation.icosphere(subdivisions=subdiv)
    v, f = s.vertices, s.faces
    keep = v[f].mean(1)[:, 2] < np.cos(np.radians(cap_deg))
    inner = f[keep][:, ::-1]
    area = lambda ff: 0.5 * np.linalg.norm(np.cross(v[ff[:, 1]] - v[ff[:, 0]], v[ff[:, 2]] - v[ff[:, 0]]), axis=1)
    m = Mesh.from_arrays(v, inner, albedo=rho, up="z")
    lumped = np.zeros(len(v))
    for k in range(3):
        np.add.at(lumped, inner[:, k], area(inner) / 3)
    return m, area(inner).sum() / area(f).sum(), lumped


def test_interreflected_integrating_sphere_closed_form():
    """Inside a sphere every surface element sees every other with the same form factor
    dA/(4πR²) (cos θ_x = cos θ_y = r/2R), so each bounce is uniform over the surface:
    T⁽ᵏ⁾(x) = (ρ(1−f))ᵏ ⟨T⁽⁰⁾⟩ with ⟨·⟩ the area mean and f the open fraction — the
    sphere multiplier of integrating-sphere theory (Goebel, Appl. Opt. 6, 125, 1967),
    which tends to ρ/(1−ρ) for a closed sphere.  A 4× (or π×) normalisation slip fails it."""
    rho = 0.5
    m, one_minus_f, lumped = _integrating_sphere(rho)
    live = ~m.orphan
    T0 = bake(m, samples=256, seed=3).transfer.astype(np.float64)
    T1 = bake(m, samples=256, seed=3, mode="interreflected", bounces=1).transfer.astype(np.float64)
    T3 = bake(m, samples=256, seed=3, mode="interreflected", bounces=3).transfer.astype(np.float64)
    mean0 = (T0 * lumped[:, None]).sum(0) / lumped.sum()
    q = rho * one_minus_f
    for T, factor in ((T1, q), (T3, q + q**2 + q**3)):
        bounce = (T - T0)[live]
        pred = factor * mean0
        scale = np.linalg.norm(pred)
        assert np.linalg.norm(bounce.mean(0) - pred) / scale < SPHERE_MEAN_RTOL
        per_vertex = np.linalg.norm(bounce - pred, axis=1) / scale
        assert np.sqrt(np.mean(per_vertex**2)) < SPHERE_VERTEX_RTOL
    # the l = 0 ratio itself: a missing 1/π or a uniform-pdf slip would be off by π or 4
    ratio = (T1 - T0)[live, 0].mean() / (q * mean0[0])
    assert 0.98 < ratio < 1.02


def test_bounce_normalisation_is_sampler_independent():
    """Uniform-sphere and cosine-weighted estimators differ by their pdf only: the bounce agrees.

    One fixed direction set serves every vertex (turned about its normal), so a
    random set's error is shared by all vertices rather than averaged away over
    them: average the uniform sampler over seeds (4096 samples: ~2 % per seed)."""
    m, _, _ = _integrating_sphere(0.6, subdiv=2)
    live = ~m.orphan

    def bounce_mean(sampler, seed, n):
        kw = dict(samples=n, sampler=sampler, seed=seed)
        return (bake(m, mode="interreflected", bounces=1, **kw).transfer - bake(m, **kw).transfer)[live, 0].mean()

    uniform = np.mean([bounce_mean("uniform", s, 4096) for s in range(6)])
    sobol = bounce_mean("sobol", 1, 4096)
    assert uniform == pytest.approx(sobol, rel=0.02)


@pytest.mark.slow
def test_convergence_rate_per_sampler():
    """RMS error of the plain estimator against the closed form on an unoccluded sphere falls at each
    sampler's rate (the control variate makes that sphere exact: the next test)."""
    m = _sphere(1)
    ref = bake(m, mode="unshadowed").transfer
    ns = [64, 256, 1024]
    slopes = {}
    for sampler in ("uniform", "cosine", "stratified", "sobol"):
        rms = []
        for n in ns:
            e = [np.sum((bake(m, samples=n, sampler=sampler, seed=s, workers=1,
                              control_variate=False).transfer - ref) ** 2, axis=1).mean()
                 for s in range(6)]
            rms.append(np.sqrt(np.mean(e)))
        slopes[sampler] = np.polyfit(np.log(ns), np.log(rms), 1)[0]
    assert -0.7 < slopes["uniform"] < -0.3 and -0.7 < slopes["cosine"] < -0.3, slopes
    assert slopes["stratified"] < -0.8, slopes  # O(n^-1)
    assert slopes["sobol"] < -1.2, slopes  # O(n^-3/2) measured -1.39 over 64 … 4096


@pytest.mark.parametrize("sampler", ["uniform", "cosine", "stratified", "sobol"])
def test_control_variate_makes_an_open_vertex_exact(sampler):
    """Every ray of a convex mesh escapes: the control variate leaves the closed form, to float32."""
    m = _sphere(1)
    ref = bake(m, mode="unshadowed").transfer
    # (uniform: directions over the sphere, of which fewer than 2 above the horizon leave no other ray for
    # the leave-one-out β: the plain estimate; 16 and 100 have enough)
    for n in ((16, 100) if sampler == "uniform" else (2, 16, 100)):
        got = bake(m, samples=n, sampler=sampler, seed=3, workers=1)
        # float32 products of the projection: ~1e-7 of the largest coefficient (0.28 ρ)
        np.testing.assert_allclose(got.transfer, ref, atol=2e-6)
        assert got.meta["control_variate"] is True
        plain = bake(m, samples=n, sampler=sampler, seed=3, workers=1, control_variate=False)
        assert np.abs(plain.transfer - ref).max() > 1e-3 and plain.meta["control_variate"] is False


def _well_cone_transfer(radius, depth=1.0, rho=0.8):
    """The closed-form transfer of the well's floor centre (4 bands): the visible cone of half-angle atan(r/h)."""
    mu0 = np.cos(np.arctan(radius / depth))
    x, w = np.polynomial.legendre.leggauss(8)  # exact for the degree-4 polynomial μ P_l(μ)
    mu = mu0 + (1 - mu0) * (x + 1) / 2
    wm = w * (1 - mu0) / 2
    ref = np.zeros(16)
    for l in range(4):
        ref[l * (l + 1)] = rho / np.pi * 2 * np.pi * np.sqrt((2 * l + 1) / (4 * np.pi)) * np.sum(
            wm * mu * special.eval_legendre(l, mu))
    return ref


@pytest.mark.slow
@pytest.mark.parametrize("sampler,n", [("uniform", 8), ("cosine", 8), ("stratified", 16), ("sobol", 16)])
def test_control_variate_is_unbiased_and_lowers_the_error(sampler, n):
    """The well's floor centre sees a cone open to 72°: over 300 seeds at a few samples, the mean of the
    control-variate estimate is the closed form within 4 standard errors per coefficient (a biased β — the
    same for every ray, for the independent samplers — read 5–7 there), and its RMS error is below the plain
    estimator's (measured 0.62–0.95 × at 8–32 samples)."""
    m = _well(3.0, 1.0)
    ref = _well_cone_transfer(3.0)
    S = 300
    est = {cv: np.array([bake(m, n_bands=4, samples=n, seed=s, sampler=sampler, workers=1,
                              control_variate=cv).transfer[0] for s in range(S)]) for cv in (True, False)}
    se = est[True].std(0, ddof=1) / np.sqrt(S)
    # 16 coefficients, 4 of them non-zero: 4 standard errors, plus the 256-gon's 1e-4 relative cone error
    assert np.all(np.abs(est[True].mean(0) - ref) <= 4 * se + 2e-4 + 1e-3 * np.abs(ref)), (est[True].mean(0), ref)
    rms = {cv: np.sqrt(np.mean(np.sum((e - ref) ** 2, axis=1))) for cv, e in est.items()}
    assert rms[True] < rms[False], rms


# ----------------------------------------------------------------------------
# invariances
# ----------------------------------------------------------------------------
def _bumpy(seed=0, subdiv=3):
    rng = np.random.default_rng(seed)
    s = trimesh.creation.icosphere(subdivisions=subdiv)
    return s.vertices * (1 + 0.3 * rng.random((len(s.vertices), 1))), s.faces


@pytest.mark.parametrize("scale", [1e-3, 1e4])
def test_scale_invariance(scale):
    v, f = _bumpy()
    ref = bake(Mesh.from_arrays(v, f, up="z"), samples=128, seed=4).transfer
    got = bake(Mesh.from_arrays(v * scale, f, up="z"), samples=128, seed=4)
    # measured bit-identical; allow one ray's contribution (ρ max|y| / S) of slack
    np.testing.assert_allclose(got.transfer, ref, atol=0.8 * 0.5 / 128)
    assert got.meta["eps"] == pytest.approx(scale * bake(Mesh.from_arrays(v, f, up="z"), samples=1).meta["eps"])


@pytest.mark.parametrize("kw", [dict(), dict(mode="interreflected", bounces=1), dict(samples="auto", tol=0.1)])
def test_bit_identical_for_any_worker_count(kw):
    v, f = _bumpy(1, 3)  # 642 vertices: two chunks
    m = Mesh.from_arrays(v, f, albedo=[0.8, 0.6, 0.4], up="z")
    a = bake(m, seed=9, workers=1, **{"samples": 64, **kw})
    b = bake(m, seed=9, workers=2, **{"samples": 64, **kw})
    np.testing.assert_array_equal(a.transfer, b.transfer)
    c = bake(m, seed=10, workers=2, **{"samples": 64, **kw})
    assert not np.array_equal(a.transfer, c.transfer)


def test_up_axis_is_a_frame_change():
    """The same surface baked with --up y equals, in the SH frame, its P-rotated copy baked with --up z."""
    v, f = _bumpy(2, 2)
    P = sh_frame_matrix("y")
    a = bake(Mesh.from_arrays(v, f, up="y"), mode="unshadowed").transfer
    b = bake(Mesh.from_arrays(v @ P.T, f, up="z"), mode="unshadowed").transfer
    np.testing.assert_allclose(a, b, atol=1e-6)


def test_seam_twins_and_orphans():
    s = trimesh.creation.icosphere(subdivisions=1)
    v = np.concatenate([s.vertices, s.vertices[:1], [[5.0, 5.0, 5.0]]])  # a twin of vertex 0, an orphan
    f = np.array(s.faces)
    f[f == 0] = np.where(np.arange((f == 0).sum()) % 2, 0, len(s.vertices))  # split vertex 0 in two
    m = Mesh.from_arrays(v, f, up="z")
    r = bake(m, samples=64, seed=0)
    assert m.orphan[-1] and (r.transfer[-1] == 0).all()
    np.testing.assert_array_equal(r.transfer[0], r.transfer[len(s.vertices)])


# ----------------------------------------------------------------------------
# adaptive samples and bands
# ----------------------------------------------------------------------------
def test_adaptive_samples_meet_the_tolerance():
    v, f = _bumpy(3, 2)
    m = Mesh.from_arrays(v, f, up="z")
    ref = bake(m, samples=8192, seed=0).transfer
    tol = 0.05
    r = bake(m, samples="auto", tol=tol, seed=1)
    sa = r.meta["samples_auto"]
    assert AUTO_MIN_SAMPLES <= sa["mean"] <= 4096 and sa["at_min"] > 0
    err = np.linalg.norm(r.transfer - ref, axis=1) / OPEN_NORM
    assert np.sqrt(np.mean(err**2)) < tol
    tighter = bake(m, samples="auto", tol=tol / 4, seed=1)
    assert tighter.meta["samples_auto"]["mean"] > sa["mean"]
    assert np.sqrt(np.mean((np.linalg.norm(tighter.transfer - ref, axis=1) / OPEN_NORM) ** 2)) < tol / 4


def test_adaptive_samples_are_worker_independent_powers_of_two():
    # 642 vertices: two chunks, so pass 2 depends on a global allocation over both
    v, f = _bumpy(5, 3)
    m = Mesh.from_arrays(v, f, up="z")
    a = bake(m, samples="auto", tol=0.02, seed=2, workers=1)
    b = bake(m, samples="auto", tol=0.02, seed=2, workers=2)
    np.testing.assert_array_equal(a.transfer, b.transfer)
    assert a.meta["samples_auto"] == b.meta["samples_auto"]
    # counts are the pilot times a power of two, so the mean lies between them
    sa = a.meta["samples_auto"]
    assert AUTO_MIN_SAMPLES < sa["mean"] < 4096 and np.log2(sa["median"] / AUTO_MIN_SAMPLES) % 1 == 0


def test_adaptive_samples_calibrate_on_the_bakes_own_rays():
    """The calibration vertices are traced with the bake's own rays: their first m0 batches are their pilot."""
    from prtbake import bake as B
    from prtbake.bake.auto_samples import auto_calibrate
    from prtbake.bake.directions import estimate
    from prtbake.bake.geometry import unique_vertices
    from prtbake.bake.plan import make_plan
    from prtbake.bake.settings import make_settings
    from prtbake.bake.trace import Stats, new_state, trace_chunk

    v, f = _bumpy(3, 2)
    m = Mesh.from_arrays(v, f, up="z")
    cal = bake(m, samples="auto", tol=0.05, seed=1).meta["samples_auto"]["calibration"]
    k = min(B.AUTO_CALIBRATION_VERTICES, m.n_vertices)
    assert cal["vertices"] <= k + B.AUTO_CALIBRATION_UNIFORM and cal["rays"] == cal["vertices"] * cal["reference_samples"]
    # tol 0.05 needs few samples: its reference is 8 × the largest count measured, not all 4096
    measured = sorted(int(n) for n in cal["rms_error_at"])
    assert cal["reference_samples"] == B.AUTO_CALIBRATION_REF_FACTOR * measured[-1] < B.AUTO_MAX_SAMPLES
    # a scrambled net's error falls faster than 1/√N (independent batches) and no faster than 1/N^1.5
    assert 0.5 < cal["rate"] < 1.5 and 0.25 < cal["kappa"] < 4.0
    errs = [cal["rms_error_at"][str(n)] for n in measured]
    assert len(errs) >= 3 and all(a > b for a, b in zip(errs, errs[1:]))
    # the same pilot: the bake's chunk state after m0 batches against _auto_calibrate's own first m0 batches
    st = make_settings(4, "shadowed", None, "auto", "sobol", 1, 0.05, 1, "z")
    rep, inverse = unique_vertices(m)
    plan = make_plan(m, st, rep, False, inverse)
    m0 = B.AUTO_MIN_SAMPLES // B.AUTO_BATCH
    state = new_state(plan, 0)
    trace_chunk(plan, state, np.full(len(state.ids), m0), Stats())
    pilot = dict(zip(state.ids.tolist(), estimate(plan, state)))
    noisy = state.hit_any & state.miss_any
    a_u = np.ones(len(rep))
    a_u[state.ids] = np.where(noisy, 1.0, 0.5)
    is_noisy = np.zeros(len(rep), dtype=bool)
    is_noisy[state.ids] = noisy
    for m_hi in (None, 4):  # every count (reference: all 4096 samples), or up to 128 (reference 1024)
        cal = auto_calibrate(plan, a_u, is_noisy, m_hi)
        pick, err_c = cal.noisy.pick, cal.noisy.err
        m_ref = cal.notes["reference_samples"] // B.AUTO_BATCH
        assert m_ref == (len(plan.ds.batch_slices) if m_hi is None else 8 * 8)
        full = new_state(plan, 0)
        trace_chunk(plan, full, np.full(len(full.ids), m_ref), Stats())
        T_ref = dict(zip(full.ids.tolist(), estimate(plan, full)))
        want = np.array([np.linalg.norm(pilot[i] - T_ref[i]) / OPEN_NORM for i in pick.tolist()])
        # the nested prefixes' difference, undone for the reference's own error: e² = d² / (1 − (m/m_ref)^(2 rate))
        nested = cal.notes["nested_rate"]  # the raw fit's rate, which the correction used
        # The projection is exact (bake.directions.exact_grid), so both routes give each vertex the same
        # transfer bits whatever their chunks' shapes and this CPU's BLAS kernel; what differs is the
        # correction factor's power: numpy's vectorised pow (SVML on AVX-512, ≤ 4 ulp) against libm's
        # (< 1 ulp), damped by 1 − x and the square root, then one division each: 16 ulp bounds it.  (A
        # float32 projection differed here by 1.2e-7 on AVX2, where OpenBLAS's sgemm rounds by the shape.)
        rtol = 16 * np.finfo(np.float64).eps
        np.testing.assert_allclose(err_c[:, 0], want / np.sqrt(1.0 - (m0 / m_ref) ** (2 * nested)), rtol=rtol)


def test_adaptive_allocation_judges_its_budget_on_measured_errors():
    from prtbake.bake.auto_samples import auto_allocate

    n = 400
    a = np.full(n, 0.1)
    r = np.full(n, 0.5)
    cap = np.full(n, 128)
    cand = 2 * 2 ** np.arange(7)  # 2 … 128 batches
    model = a[:, None] * cand[None, :] ** -0.5
    plain = auto_allocate(a, r, 2, cap, 0.03)
    # measured errors twice the model's on a sample of the vertices: the allocation takes more
    pick = np.arange(0, n, 4)
    everyone = np.ones(n, dtype=bool)
    checked = auto_allocate(a, r, 2, cap, 0.03, check=(everyone, pick, 2 * model[pick]))
    assert checked.sum() > plain.sum()
    j = np.log2(checked / 2).astype(int)
    assert np.sqrt(np.mean((2 * model[np.arange(n), j]) ** 2)) <= 0.03  # on the measured errors
    # measured equal to the model: the same allocation
    np.testing.assert_array_equal(auto_allocate(a, r, 2, cap, 0.03, check=(everyone, pick, model[pick])), plain)


def test_fully_open_and_blocked_vertices_stop_early():
    m = _sphere(1)  # convex: every ray escapes
    # the one-ray error n / (√(4π) N) / OPEN_NORM at 4 bands and 32 rays is 0.077 < 0.2 (before its
    # calibration, which on a convex mesh measures no error and keeps √(3/k) of it): the minimum
    assert bake(m, samples="auto", tol=0.2, seed=0).meta["samples_auto"]["at_min"] == m.n_vertices
    # whatever the tolerance, an all-open vertex stops at AUTO_UNIFORM_CAP, far below the maximum
    sa = bake(m, samples="auto", tol=1e-6, seed=0).meta["samples_auto"]
    assert sa["mean"] == AUTO_UNIFORM_CAP and sa["at_max"] == 0


def test_bands_auto_picks_the_fewest_bands_meeting_tol():
    v, f = _bumpy(4, 2)
    m = Mesh.from_arrays(v, f, up="z")
    notes = []
    r = bake(m, n_bands="auto", tol=0.1, samples=128, seed=0, log=notes.append)
    ba = r.meta["bands_auto"]
    n = ba["chosen"]
    assert r.meta["n_bands"] == n and r.transfer.shape[1] == n * n and not ba["light_aware"]
    errs = ba["error_by_bands"]
    assert errs[str(n)] <= 0.1 and all(errs[str(k)] > 0.1 for k in range(1, n))
    # the measure falls with n and at the cap is the estimated tail beyond it alone
    N = ba["max_bands"]
    e = [errs[str(k)] for k in range(1, N + 1)]
    assert all(a >= b for a, b in zip(e, e[1:]))
    assert e[-1] == pytest.approx(np.sqrt(ba["tail_beyond_max"]), abs=1e-6)  # meta rounds to 6 decimals
    # the decision's own bake of a vertex subset (_bands_probe) is seeded: deterministic all the same
    np.testing.assert_array_equal(bake(m, n_bands="auto", tol=0.1, samples=128, seed=0, workers=1).transfer,
                                  r.transfer)
    assert notes and f"{n} bands" in notes[0]


def _clamped_cosine_truncation(rho, N):
    """Closed form: the error of keeping n = 1 … N bands of ρ max(0, cos)/π, over OPEN_NORM (every band beyond)."""
    z2 = (sh.clamped_cosine_zonal(N) / np.pi) ** 2
    return rho * np.sqrt(np.maximum(OPEN_NORM**2 - np.cumsum(z2), 0.0)) / OPEN_NORM


def test_bands_auto_unshadowed_truncation_is_the_closed_form():
    """Unshadowed (exact) transfer: ‖f‖² = ρ² OPEN_NORM² is known, so every band beyond the cap is counted exactly."""
    m = _sphere(2)
    ba = bake(m, n_bands="auto", mode="unshadowed", tol=0.05).meta["bands_auto"]
    N = ba["max_bands"]
    got = np.array([ba["error_by_bands"][str(n)] for n in range(1, N + 1)])
    # the baked bands are the float32 transfer's, the meta rounds to 6 decimals
    np.testing.assert_allclose(got, _clamped_cosine_truncation(float(m.albedo[0, 0]), N), atol=FLOAT32_TRANSFER + 1e-6)
    assert got[-1] > 0.01  # 12 bands of a cosine lobe still miss 1.2 % of OPEN_NORM


def test_bands_auto_shadowed_measures_the_tail_on_an_open_convex_mesh():
    """Shadowed, every vertex open: the decision's own rays (_bands_probe) give the closed form, tail included."""
    m = _sphere(2)
    ba = bake(m, n_bands="auto", tol=0.05, seed=3).meta["bands_auto"]
    N = ba["max_bands"]
    got = np.array([ba["error_by_bands"][str(n)] for n in range(1, N + 1)])
    np.testing.assert_allclose(got, _clamped_cosine_truncation(float(m.albedo[0, 0]), N), atol=BANDS_PROBE_OPEN_ATOL)
    exact = _clamped_cosine_truncation(float(m.albedo[0, 0]), N)
    assert ba["met_tol"] and ba["chosen"] == 1 + int(np.flatnonzero(exact <= 0.05)[0])  # 5 bands (0.0354 at 5)


def test_bands_auto_with_a_light_is_light_aware():
    m = _sphere(2)
    N = AUTO_MAX_BANDS
    const = np.zeros((N * N, 3))
    const[0] = 1.0  # a constant sky: only band 0 matters
    ba = bake(m, n_bands="auto", mode="unshadowed", tol=0.01, light=const).meta["bands_auto"]
    assert ba["chosen"] == 1 and ba["light_aware"]
    # a narrow cone (sun-like) needs more bands than a wide one at the same tolerance
    from prtbake.lighting import cone_light

    wide = cone_light([0, 0, 1], np.radians(80), [1, 1, 1], N)
    sun = cone_light([0, 0, 1], np.radians(5), [1, 1, 1], N)
    bw = bake(m, n_bands="auto", mode="unshadowed", tol=0.02, light=wide).meta["bands_auto"]
    bs = bake(m, n_bands="auto", mode="unshadowed", tol=0.02, light=sun).meta["bands_auto"]
    assert bw["chosen"] < bs["chosen"]
    # the choice is the fewest bands meeting tol for the light as given, computed directly
    T = bake(m, n_bands=N, mode="unshadowed").transfer.astype(np.float64)
    full = T @ sun
    rel = [np.linalg.norm(T[:, : n * n] @ sun[: n * n] - full) / np.linalg.norm(full) for n in range(1, N + 1)]
    assert rel[bs["chosen"] - 1] <= 0.02 and rel[bs["chosen"] - 2] > 0.02
    with pytest.raises(ValueError, match="light"):
        bake(m, n_bands="auto", light=np.zeros((5, 3)))


# ----------------------------------------------------------------------------
# files
# ----------------------------------------------------------------------------
def test_npz_file_layout_and_meta(tmp_path):
    m = _sphere(1, albedo=0.5)
    r = bake(m, samples=32, seed=0)
    p = save_transfer(tmp_path / "t.npz", r)
    with np.load(p, allow_pickle=False) as z:
        assert z["transfer"].dtype == np.float32 and z["transfer"].shape == (m.n_vertices, 16)
        assert z["vertices"].dtype == np.float64 and z["faces"].dtype == np.int64
        assert z["albedo"].dtype == np.float32 and z["vertex_index"].dtype == np.int64
        meta = json.loads(str(z["meta"]))
    for key in ("n_bands", "mode", "bounces", "samples", "sampler", "seed", "up", "sh_convention",
                "prtbake_version", "mesh_hash", "source"):
        assert key in meta
    assert meta["format"] == "prtbake-transfer" and meta["format_version"] == 1
    assert meta["sh_convention"] == "real-noCS-l(l+1)+m"
    assert meta["mesh_hash"] == mesh_hash(m.vertices, m.faces)
    back = load_transfer(p)
    np.testing.assert_array_equal(back.transfer, r.transfer)
    back.check_mesh(m.vertices, m.faces)
    with pytest.raises(PrtbakeError, match="different mesh"):
        back.check_mesh(m.vertices * 2, m.faces)
    with pytest.raises(PrtbakeError, match="--up y"):
        back.check_up("y")


def test_glb_carries_the_transfer_as_vec4_attributes(tmp_path):
    m = _sphere(1, albedo=[0.9, 0.5, 0.2])
    r = bake(m, n_bands=3, samples=32, seed=0)  # (v, 3, 9): 27 values, 7 VEC4 attributes
    p = save_transfer(tmp_path / "t.glb", r)
    scene = trimesh.load(p, process=False)
    g = next(iter(scene.geometry.values()))
    names = [f"_TRANSFER{i}" for i in range(7)]
    flat = np.concatenate([g.vertex_attributes[k] for k in names], axis=1)
    assert all(g.vertex_attributes[k].shape == (m.n_vertices, 4) for k in names)
    assert g.vertex_attributes["_TRANSFER0"].dtype == np.float32
    np.testing.assert_array_equal(flat[:, :27], r.transfer.reshape(m.n_vertices, 27))
    assert (flat[:, 27:] == 0).all()
    np.testing.assert_allclose(g.vertices, m.vertices, atol=1e-6)
    back = load_transfer(p)
    np.testing.assert_array_equal(back.transfer, r.transfer)
    assert back.meta["mesh_hash"] == r.meta["mesh_hash"]


def test_bad_transfer_files(tmp_path):
    m = _sphere(1)
    r = bake(m, samples=16, seed=0)
    p = save_transfer(tmp_path / "t.npz", r)
    with np.load(p, allow_pickle=False) as z:
        d = {k: z[k] for k in z.files}
    meta = json.loads(str(d["meta"]))
    for change, match in (({"format": "other"}, "not a prtbake transfer"), ({"format_version": 9}, "format_version"),
                          ({"sh_convention": "CS"}, "SH convention")):
        bad = dict(d, meta=np.array(json.dumps({**meta, **change})))
        np.savez(tmp_path / "bad.npz", **bad)
        with pytest.raises(PrtbakeError, match=match):
            load_transfer(tmp_path / "bad.npz")
    np.savez(tmp_path / "moved.npz", **dict(d, vertices=d["vertices"] + 1))
    with pytest.raises(PrtbakeError, match="mesh_hash"):
        load_transfer(tmp_path / "moved.npz")
    with pytest.raises(PrtbakeError, match="meta lacks"):
        validate_meta({k: v for k, v in meta.items() if k != "seed"})
    with pytest.raises(PrtbakeError, match="unknown output format"):
        save_transfer(tmp_path / "t.txt", r)


# ----------------------------------------------------------------------------
# the command line
# ----------------------------------------------------------------------------
@pytest.fixture
def tri_obj(tmp_path):
    p = tmp_path / "tri.obj"
    p.write_text("v 0 0 0\nv 1 0 0\nv 0 1 0\nv 0 0 1\nf 1 3 2\nf 1 2 4\nf 1 4 3\nf 2 3 4\n")
    return p


def test_cli_bake_npz_and_glb(tmp_path, tri_obj, capsys):
    out = tmp_path / "o.npz"
    assert main(["bake", str(tri_obj), "-o", str(out), "--samples", "32", "--bands", "3", "--quiet"]) == 0
    assert capsys.readouterr().err == ""
    tf = load_transfer(out)
    assert tf.transfer.shape == (4, 9) and tf.meta["samples"] == 32 and tf.meta["up"] == "y"
    assert tf.meta["control_variate"] is True
    plain = tmp_path / "plain.npz"
    assert main(["bake", str(tri_obj), "-o", str(plain), "--samples", "32", "--bands", "3", "--quiet",
                 "--no-control-variate"]) == 0
    tp = load_transfer(plain)
    assert tp.meta["control_variate"] is False
    want = bake(load_mesh(tri_obj), samples=32, n_bands=3, control_variate=False).transfer
    np.testing.assert_array_equal(tp.transfer, want)
    glb = tmp_path / "o.glb"
    assert main(["bake", str(tri_obj), "-o", str(glb), "--mode", "interreflected", "--bounces", "1",
                 "--samples", "16", "--up", "z", "--bands", "auto", "--tol", "0.2"]) == 0
    err = capsys.readouterr().err
    assert "--bands auto:" in err and "baked 4 vertices" in err
    assert load_transfer(glb).meta["mode"] == "interreflected"
    assert main(["bake", str(tri_obj), "-o", str(out), "--samples", "16", "--bands", "auto", "--probe",
                 "constant:rgb=1", "--quiet"]) == 0
    ba = load_transfer(out).meta["bands_auto"]
    assert ba["light_aware"] and ba["chosen"] == 1  # a constant light needs band 0 only


@pytest.mark.parametrize(
    "argv,match",
    [
        (["{missing}"], "not found"),
        (["{bad_suffix}"], "unknown mesh format"),
        (["{empty}"], "no triangles"),
        (["{nan}"], "NaN or Inf"),
        (["{tri}", "--bands", "0"], "--bands must be between 1 and 16"),
        (["{tri}", "--bands", "99"], "--bands must be between 1 and 16"),
        (["{tri}", "--bands", "four"], "--bands must be an integer or 'auto'"),
        (["{tri}", "--samples", "0"], "--samples must be between 1 and"),
        (["{tri}", "--samples", "-5"], "--samples must be between 1 and"),
        (["{tri}", "--tol", "0"], "--tol must be a positive number"),
        (["{tri}", "--bounces", "2"], "--bounces needs --mode interreflected"),
        (["{tri}", "--workers", "0"], "--workers must be between 1 and"),
        (["{tri}", "--seed", "-1"], "--seed must be between 0 and"),
    ],
)
@pytest.mark.parametrize("suffix", [".npz", ".glb"])
def test_cli_bad_input_one_line_error_no_output(tmp_path, tri_obj, capsys, argv, match, suffix):
    files = {"missing": tmp_path / "nope.obj", "bad_suffix": tmp_path / "m.xyz", "empty": tmp_path / "e.obj",
             "nan": tmp_path / "n.obj", "tri": tri_obj}
    files["bad_suffix"].write_text("v 0 0 0\n")
    files["empty"].write_text("")
    files["nan"].write_text("v 0 0 0\nv nan 0 0\nv 0 1 0\nf 1 2 3\n")
    argv = [a.format(**{k: str(v) for k, v in files.items()}) for a in argv]
    fresh = tmp_path / f"fresh{suffix}"
    assert main(["bake", *argv, "-o", str(fresh), "--quiet"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("prtbake: error:") and len(err.splitlines()) == 1 and match in err, err
    assert not fresh.exists()
    # an existing output file is left untouched
    kept = tmp_path / f"kept{suffix}"
    kept.write_bytes(b"precious")
    assert main(["bake", *argv, "-o", str(kept), "--quiet"]) == 2
    assert kept.read_bytes() == b"precious"
    assert sorted(p.name for p in tmp_path.iterdir() if p.name.startswith(".")) == []


def test_cli_unknown_output_format(tmp_path, tri_obj, capsys):
    assert main(["bake", str(tri_obj), "-o", str(tmp_path / "o.exr"), "--quiet"]) == 2
    assert "unknown output format" in capsys.readouterr().err
    assert main(["bake", str(tri_obj), "-o", str(tmp_path / "no" / "o.npz"), "--quiet"]) == 2
    assert "output folder does not exist" in capsys.readouterr().err


@pytest.mark.data
@pytest.mark.skipif(not (DATA / "meshes" / "gltf" / "Duck.glb").is_file(), reason="../shared/data absent")
def test_cli_bakes_a_real_gltf(tmp_path):
    out = tmp_path / "duck.npz"
    assert main(["bake", str(DATA / "meshes" / "gltf" / "Duck.glb"), "-o", str(out), "--samples", "16",
                 "--quiet"]) == 0
    tf = load_transfer(out)
    assert tf.coloured and np.isfinite(tf.transfer).all()


def test_bench_bake_runs_on_a_small_mesh(tmp_path, capsys):
    s = trimesh.creation.icosphere(subdivisions=2)
    p = tmp_path / "ico.ply"
    s.export(p)
    assert main(["bench", "bake", "--mesh", str(p), "--samples", "16", "--profile", "--one-worker"]) == 0
    out = capsys.readouterr().out
    assert "ratio" in out and "ico.ply" in out and "RAYS (Embree)" in out


def test_bench_bake_times_the_command_and_the_bounces(tmp_path, capsys):
    s = trimesh.creation.icosphere(subdivisions=1)
    p = tmp_path / "ico.ply"
    s.export(p)
    assert main(["bench", "bake", "--mesh", str(p), "--samples", "8", "--command", "--bounces", "1", "--orders"]) == 0
    out = capsys.readouterr().out
    assert "orders on ico.ply, S=8" in out and "direction-major, blocks of 8" in out
    assert "thr-ceil" in out and "command ico.ply, S=8: whole 'prtbake bake'" in out and "bytecode cached" in out
    assert "bounces ico.ply, S=8, 1 bounces: shadowed" in out and "traced again" in out


def _grid(n, origin, e1, e2):
    i, j = np.meshgrid(np.arange(n + 1), np.arange(n + 1), indexing="ij")
    v = origin + i.ravel()[:, None] * e1 / n + j.ravel()[:, None] * e2 / n
    idx = np.arange((n + 1) ** 2).reshape(n + 1, n + 1)
    a, b, c, d = idx[:-1, :-1].ravel(), idx[1:, :-1].ravel(), idx[1:, 1:].ravel(), idx[:-1, 1:].ravel()
    return v, np.concatenate([np.stack([a, b, c], 1), np.stack([a, c, d], 1)])


#: split-crease floor vertices against the exact quarter-space transfer:
#: measured 0.010 of OPEN_NORM with the pulled origin, 0.53–0.69 without it
CREASE_TOL = 0.05


def test_split_crease_vertex_sees_only_its_side_of_the_wall():
    """A floor vertex on an unwelded floor–wall crease lies in the wall's plane; with the
    origin pulled towards its own faces it sees exactly the half-space in front of the wall."""
    from prtbake.rotation import axis_angle_to_matrix

    fv, ff = _grid(8, np.zeros(3), np.array([1.0, 0, 0]), np.array([0, 1.0, 0]))  # floor, +z
    wv, wf = _grid(8, np.zeros(3), np.array([0, 1.0, 0]), np.array([0, 0, 1.0]))  # wall x = 0, +x
    R = axis_angle_to_matrix([0.3, -0.5, 0.8], 0.7)  # a generic turn: no axis-aligned luck
    m = Mesh.from_arrays(np.concatenate([fv, wv]) @ R.T, np.concatenate([ff, wf + len(fv)]), up="z")
    crease = np.flatnonzero((np.abs(fv[:, 0]) < 1e-12) & (fv[:, 1] > 0) & (fv[:, 1] < 1))
    # exact: (ρ/π) ∫_{x > 0, z > 0} z y_i dω, Gauss–Legendre in z × midpoints in φ ∈ (−π/2, π/2)
    x, w = np.polynomial.legendre.leggauss(64)
    mu, wm = 0.5 * (x + 1), 0.5 * w
    ph = -np.pi / 2 + np.pi * (np.arange(256) + 0.5) / 256
    MU, PH = np.meshgrid(mu, ph, indexing="ij")
    s = np.sqrt(1 - MU**2)
    d = np.stack([s * np.cos(PH), s * np.sin(PH), MU], -1).reshape(-1, 3)
    ref = 0.8 / np.pi * ((wm[:, None] * np.full(256, np.pi / 256)).ravel() * d[:, 2]) @ _y_scipy(d @ R.T, 4)
    T = bake(m, samples=256, seed=0).transfer
    err = np.linalg.norm(T[crease] - ref, axis=1) / OPEN_NORM
    assert err.max() < CREASE_TOL, err


def test_scene_bands_auto_uses_the_scene_light():
    """A scene file with bands = "auto" bakes light-aware under its own probe."""
    from prtbake.scenes import bake_scene, load_scene, scenes_dir

    sc = load_scene(scenes_dir() / "knot.toml")  # analytic sun-sky: no data files needed
    _, r = bake_scene(sc, overrides={"bands": "auto", "samples": 16}, workers=1)
    ba = r.meta["bands_auto"]
    assert ba["light_aware"] and ba["tol_unit"] == "relative relit radiance"


def test_adaptive_samples_on_a_mesh_with_orphans_of_degenerate_faces():
    """A vertex used only by a degenerate face is an orphan (no unique id): the pilot's smoothing skips
    that face (it raised on bun_zipper_res2.ply) and the orphan gets zero transfer."""
    v, f = _bumpy(2, 2)
    n = len(v)
    # the most shadowed vertex last (the old code read the orphan's id −1 as the last vertex, and only
    # raised when that one was noisy)
    k = int(np.argmin(bake(Mesh.from_arrays(v, f, up="z"), samples=64, seed=0).transfer[:, 0]))
    order = np.r_[np.delete(np.arange(n), k), k]
    v, f = v[order], np.argsort(order)[f]
    v = np.concatenate([v[:-1], [[5.0, 5.0, 5.0]], v[-1:]])  # the orphan goes before it
    f = np.where(f == n - 1, n, f)
    f = np.concatenate([f, [[n, n - 1, n - 1]]])  # degenerate: vertex n − 1 is used by no proper face
    m = Mesh.from_arrays(v, f, up="z")
    assert m.orphan[n - 1] and m.orphan.sum() == 1
    r = bake(m, samples="auto", tol=0.05, seed=1)
    assert np.all(r.transfer[n - 1] == 0) and np.all(np.isfinite(r.transfer))
    assert AUTO_MIN_SAMPLES <= r.meta["samples_auto"]["mean"] <= 4096


def test_projection_is_exact_whatever_the_block_shape():
    """A batch's projection is exact: each row's bits equal the exactly rounded sum (math.fsum) of its
    visible rows of the grid weights, however many rows are projected together (BLAS sums in an order
    that depends on the matrix's shape and the CPU's kernel; an exact sum has no order to depend on)."""
    import math

    from prtbake.bake.directions import exact_grid
    from prtbake.bake.trace import project

    rng = np.random.default_rng(11)
    for n, c in ((16, 16), (256, 17), (1024, 144)):
        WY = rng.standard_normal((n, c)) * np.exp(rng.uniform(-20, 2, size=(n, 1)))  # many exponents
        WYx = exact_grid(WY, n)
        assert np.max(np.abs(WYx - WY)) <= np.abs(WY).max() * n * 2.0 ** -51  # the grid's step bounds it
        vis = rng.random((37, n)) < 0.6
        full = project(vis, WYx)
        for i in (0, 5, 36):
            assert np.array_equal(project(vis[i:i + 1], WYx)[0], full[i])
            exact = [math.fsum(WYx[vis[i], j].tolist()) for j in range(c)]
            assert np.array_equal(full[i], np.array(exact))


def test_direction_sets_are_cached_read_only_and_change_no_bit():
    """One direction set per setting, shared by every bake with it (read-only, so no bake can change another's);
    a bake from the cache gives the same bytes as one that draws its set afresh."""
    from prtbake.bake import directions
    from prtbake.bake.settings import make_settings

    st = make_settings(4, "shadowed", None, 64, "sobol", 3, 0.05, 1, "y")
    a = directions.shared_direction_set(st)
    assert directions.shared_direction_set(make_settings(4, "shadowed", None, 64, "sobol", 3, 0.05, 2, "y")) is a
    assert directions.shared_direction_set(make_settings(4, "shadowed", None, 64, "sobol", 4, 0.05, 1, "y")) is not a
    with pytest.raises(ValueError):
        a.WY[0, 0] = 1.0
    from prtbake.study.surface import box_on_floor

    mesh = box_on_floor()
    bake(mesh, 4, samples=64, seed=3, workers=1)
    cached = bake(mesh, 4, samples=64, seed=3, workers=1)  # its set from the cache
    directions.clear_direction_sets()
    fresh = bake(mesh, 4, samples=64, seed=3, workers=1)
    assert cached.transfer.tobytes() == fresh.transfer.tobytes()
