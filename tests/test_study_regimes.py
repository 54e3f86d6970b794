"""Failure regimes: band truncation and ringing, ray epsilon, grazing geometry.

Each study runs once, ``--quick``, into a temporary folder; the tests read
its CSV and assert the trends and that prtbake's defaults stay correct in
each regime (and, where instructive, that the naive alternative fails).
"""

import math
from collections import defaultdict

import numpy as np
import pytest

from prtbake import sh
from prtbake.cli import main
from prtbake.study import bands, epsilon, grazing
from prtbake.study.kit import read_csv

from tolerances import CAP_TRANSFER_VS_FIBONACCI, FLOAT32_TRANSFER, GRAZING_VISIBLE, GROUNDTRUTH_SIGMAS

pytest.importorskip("matplotlib")


def _run(tmp_path_factory, name, *extra):
    out = tmp_path_factory.mktemp(name)
    assert main(["study", name, "--quick", "-o", str(out), *extra]) == 0
    return out


# ----------------------------------------------------------------------------
# bands (Chart 2) and ringing
# ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def bands_out(tmp_path_factory):
    return _run(tmp_path_factory, "bands")


@pytest.fixture(scope="module")
def band_rows(bands_out):
    table = defaultdict(dict)
    for r in read_csv(bands_out / "bands.csv"):
        table[r["probe"], r["surface"], r["window"]][int(r["n_bands"])] = r
    return table


def _curve(table, probe, surface, window="none", col="rel_rms_error"):
    rows = table[probe, surface, window]
    ns = sorted(rows)
    return ns, [float(rows[n][col]) for n in ns]


SMOOTH, STUDIO, SUN = "sky (gradient)", "studio (procedural)", "sun+sky (procedural)"


def test_bands_outputs(bands_out):
    for f in ("bands.csv", "bands_groundtruth.csv", "bands.png", "ringing.png", "bands.md"):
        assert (bands_out / f).stat().st_size > 0, f
    assert (bands_out / "bands.png").stat().st_size < 150_000


def test_error_falls_with_bands_for_the_smooth_probe(band_rows):
    # unshadowed, the error's norm over normals is Σ_{l ≥ n} A_l² Σ_m L_lm²: non-increasing in n
    ns, es = _curve(band_rows, SMOOTH, "sphere")
    assert ns == list(range(1, 13))
    assert all(b <= a * (1 + 1e-9) for a, b in zip(es, es[1:])), es
    assert es[-1] < es[0] / 1000, es
    # shadowed, a new band's cross terms can lift a plateau by a few per cent: within 5 % of monotone
    ns, es = _curve(band_rows, SMOOTH, "floor")
    assert all(e <= 1.05 * min(es[:k]) for k, e in enumerate(es) if k), es
    assert es[-1] < es[0] / 300, es
    # unshadowed: every odd band above 1 adds nothing (A_l = 0), so the curve has plateaus
    ns, es = _curve(band_rows, SMOOTH, "sphere")
    assert es[3] == pytest.approx(es[2], rel=1e-9) and es[5] == pytest.approx(es[4], rel=1e-9)


def test_the_knee(band_rows):
    # Ramamoorthi & Hanrahan: 9 coefficients capture irradiance; after the knee each band buys far less
    ns, es = _curve(band_rows, SMOOTH, "sphere")
    k = bands.knee(ns, es)
    assert k == 3
    before, after = bands.decay_rates(ns, es, k)
    assert before > 3 * after, (before, after)
    # a sun-lit sky needs more bands than a smooth one for 1 %, on both surfaces
    for surface in ("sphere", "floor"):
        smooth = bands.bands_for(*_curve(band_rows, SMOOTH, surface), bands.TOL_1PCT)
        sun = bands.bands_for(*_curve(band_rows, SUN, surface), bands.TOL_1PCT)
        assert smooth is not None and smooth <= 4
        assert sun is None or sun > smooth + 4


def test_knee_helper_on_a_constructed_curve():
    # two straight lines in log error: steep to n = 4, shallow after
    ns = list(range(1, 13))
    es = [10.0 ** (-n) if n <= 4 else 10.0 ** (-4 - 0.1 * (n - 4)) for n in ns]
    assert bands.knee(ns, es) == 4


def test_default_converges_for_every_probe(band_rows):
    # prtbake's default (no window) keeps converging at every band count for every probe
    for probe in (SMOOTH, STUDIO, SUN):
        for surface in ("sphere", "floor"):
            ns, es = _curve(band_rows, probe, surface)
            assert es[-1] < es[0] / 5, (probe, surface, es)


def test_ringing_and_the_windows_that_fix_it(band_rows):
    # a smooth probe does not ring
    for n in range(1, 13):
        assert float(band_rows[SMOOTH, "floor", "none"][n]["negative_probe_fraction"]) == 0.0
    # the sun rings: from 3 bands on, > 30 % of the sphere of directions sees negative radiance ...
    _, neg = _curve(band_rows, SUN, "floor", "none", "negative_probe_fraction")
    assert min(neg[2:]) > 0.3
    # ... and so does the relit contact shadow on the floor
    _, negf = _curve(band_rows, SUN, "floor", "none", "negative_relit_fraction")
    assert max(negf) > 0.003
    for probe in (SUN, STUDIO):
        _, none = _curve(band_rows, probe, "floor", "none", "negative_probe_fraction")
        for win in ("hanning", "lanczos", "nonnegative"):
            _, w = _curve(band_rows, probe, "floor", win, "negative_probe_fraction")
            assert all(b <= a for a, b in zip(none[2:], w[2:])), (probe, win)
            assert sum(w[2:]) < 0.85 * sum(none[2:]), (probe, win)
            _, wf = _curve(band_rows, probe, "floor", win, "negative_relit_fraction")
            assert max(wf) <= 0.001, (probe, win, wf)
        # the nonnegative window is checked on Fibonacci points only (prtbake.sh.window): between them
        # dips of ~1e-3 of the mean radiance survive on < 0.1 % of the sphere, against -2 .. -15 x the
        # mean over > 30 % of it without a window
        _, nn = _curve(band_rows, probe, "floor", "nonnegative", "negative_probe_fraction")
        _, depth = _curve(band_rows, probe, "floor", "nonnegative", "probe_min_over_mean")
        _, depth0 = _curve(band_rows, probe, "floor", "none", "probe_min_over_mean")
        assert max(nn) < 1e-3 and min(depth) > -3e-3, (nn, depth)
        assert min(depth0[2:]) < -1.0
        # ... at a price in accuracy the study records
        _, e_none = _curve(band_rows, probe, "floor", "none")
        _, e_nn = _curve(band_rows, probe, "floor", "nonnegative")
        assert e_nn[-1] > e_none[-1]


def test_reference_agrees_with_the_groundtruth_renderer(bands_out):
    rows = read_csv(bands_out / "bands_groundtruth.csv")
    assert len(rows) == 6
    for r in rows:
        assert float(r["groundtruth_vs_reference"]) <= GROUNDTRUTH_SIGMAS * float(r["groundtruth_noise"]), r


def test_floor_transfer_against_a_dense_fibonacci_sum():
    pts = np.array([[0.3, 0.1, 0.0], [1.0, -0.5, 0.0], [2.5, 2.0, 0.0]])
    T = bands.floor_transfer(pts, 8)
    n = 500_000
    d = sh.fibonacci_sphere(n)
    d = d[d[:, 2] > 0]
    axis, cos_a = bands.sphere_cap(pts)
    Y = sh.eval_sh(d, 8)
    for k in range(len(pts)):
        vis = (d @ axis[k]) < cos_a[k]
        dense = (4 * np.pi / n) * ((vis * d[:, 2]) / np.pi) @ Y
        assert np.abs(dense - T[k]).max() < CAP_TRANSFER_VS_FIBONACCI
    # the contact point sees nothing
    assert np.abs(bands.floor_transfer(np.zeros((1, 3)), 4)).max() < 1e-14


# ----------------------------------------------------------------------------
# epsilon: acne and light leaks across scales
# ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def eps_out(tmp_path_factory):
    return _run(tmp_path_factory, "epsilon")


def _eps_rows(out):
    rows = {}
    for r in read_csv(out / "epsilon.csv"):
        rows[r["scene"], float(r["scale"]), r["policy"]] = r
    return rows


def test_scale_aware_epsilon_is_invariant_across_scales(eps_out):
    rows = _eps_rows(eps_out)
    for s in epsilon.QUICK_SCALES:
        for scene in ("dome", "sheet"):
            r = rows[scene, s, "prtbake scale-aware"]
            assert int(r["wrong_occluded"]) == 0 and int(r["wrong_escaped"]) == 0, r
            assert float(r["eps_over_diagonal"]) == pytest.approx(1e-5)


def test_fixed_and_zero_epsilon_break(eps_out):
    rows = _eps_rows(eps_out)
    leak = lambda r: int(r["wrong_escaped"]) / int(r["rays_truly_blocked"])  # noqa: E731
    acne = lambda r: int(r["wrong_occluded"]) / int(r["rays"])  # noqa: E731
    # a fixed 1e-4 jumps over a 1e-3-of-the-scene gap in a millimetre-sized scene: every blocked ray leaks ...
    assert leak(rows["sheet", 1e-3, "fixed 1e-4"]) > 0.99
    # ... and vanishes under float32 rounding in a 10 km scene: acne on a surface no ray can hit
    assert acne(rows["dome", 1e4, "fixed 1e-4"]) > 0.1
    # at unit scale it is fine
    assert acne(rows["dome", 1.0, "fixed 1e-4"]) == 0 and leak(rows["sheet", 1.0, "fixed 1e-4"]) == 0
    # no offset at all: acne at every scale
    for s in epsilon.QUICK_SCALES:
        assert acne(rows["dome", s, "zero"]) > 0.3


def test_default_bake_is_scale_invariant(eps_out):
    rows = read_csv(eps_out / "epsilon_bake.csv")
    assert len(rows) == 2 * len(epsilon.QUICK_SCALES)
    for r in rows:
        assert float(r["max_rel_transfer_change_vs_scale_1"]) <= FLOAT32_TRANSFER, r
        if r["scene"] == "dome":  # no acne: every vertex fully open
            assert float(r["max_abs_visible_error"]) <= FLOAT32_TRANSFER, r
        else:  # no leak: the floor under the sheet stays dark (exact visible fraction ~1e-5)
            assert float(r["visible_fraction_bake"]) <= 1e-3, r


def test_sheet_view_factor_closed_form():
    # far from the edges the sheet covers the whole sky: visible fraction ~ 0; the corner formula of a
    # quarter-infinite rectangle is exactly 1/4
    assert epsilon.corner_view_factor(1e9, 1e9, 1.0) == pytest.approx(0.25, abs=1e-8)
    v = epsilon.sheet_visible_fraction(np.array([[0.0, 0.0, 0.0], [0.5, 0.0, 0.5]]))
    assert 0 <= v[0] < v[1] < 0.01


# ----------------------------------------------------------------------------
# grazing geometry
# ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def grazing_rows(tmp_path_factory):
    out = _run(tmp_path_factory, "grazing")
    assert (out / "grazing.png").exists() and (out / "grazing.md").exists()
    return {(r["case"], r["variant"]): r for r in read_csv(out / "grazing.csv")}


WELL_POSED = ("crease, welded", "convex edge, welded", "thin slab wall", "sheet wall", "coplanar duplicates",
              "double-sided sheet")


@pytest.mark.parametrize("case", WELL_POSED)
def test_default_bake_is_right_on_grazing_geometry(grazing_rows, case):
    r = grazing_rows[case, "default"]
    assert float(r["max_transfer_error"]) <= grazing.VERTEX_TOL, r
    assert float(r["max_abs_visible_error"]) <= GRAZING_VISIBLE, r


@pytest.mark.parametrize("case", ("convex edge, welded", "coplanar duplicates", "double-sided sheet"))
def test_zero_epsilon_fails_there(grazing_rows, case):
    assert float(grazing_rows[case, "zero ε"]["wrong_vertex_fraction"]) > 0.5


@pytest.mark.parametrize("case", ["crease, split: floor", "crease, split: wall", pytest.param(
    "floor under a sheet wall", marks=pytest.mark.xfail(
        strict=True, reason="a floor vertex exactly under a zero-thickness wall belongs to both sides: no origin "
                            "rule gives the average of the two quarter spaces; see docs/study-regimes.md"))])
def test_default_bake_on_vertices_in_an_occluders_plane(grazing_rows, case):
    assert float(grazing_rows[case, "default"]["max_transfer_error"]) <= grazing.VERTEX_TOL


@pytest.mark.parametrize("case", ("crease, split: floor", "crease, split: wall") + WELL_POSED)
def test_inward_origin_shift_fixes_split_creases_and_breaks_nothing(grazing_rows, case):
    r = grazing_rows[case, "inward"]
    assert float(r["max_transfer_error"]) <= grazing.VERTEX_TOL, r


def test_wedge_transfer_closed_forms():
    # the half space y > 0 weighted by the normal +y is the open hemisphere
    ey = np.array([0.0, 1.0, 0.0])
    assert np.allclose(grazing.wedge_transfer(ey, 4, 0, math.pi), grazing.open_transfer(ey, 4), atol=1e-14)
    # a quarter space weighted by +y holds half of the cosine: DC = y00 / 2
    q = grazing.wedge_transfer(ey, 4, 0, math.pi / 2)
    assert q[0] == pytest.approx(0.25 / math.sqrt(math.pi), abs=1e-14)
    # the two quarters add up to the half space
    q2 = grazing.wedge_transfer(ey, 4, math.pi / 2, math.pi)
    assert np.allclose(q + q2, grazing.open_transfer(ey, 4), atol=1e-14)


# ----------------------------------------------------------------------------
# the ray-throughput bench (Open3D optional)
# ----------------------------------------------------------------------------
def test_bench_rays_runs(capsys):
    assert main(["bench", "rays", "--max-vertices", "512", "--samples", "16", "--repeats", "1"]) == 0
    text = capsys.readouterr().out
    assert "prtbake internal, 1 thread" in text
    try:
        import open3d  # noqa: F401
    except ImportError:
        assert "Open3D is not installed" in text
    else:
        assert "ratio prtbake / Open3D" in text
        agree = float(text.split("agreement on occlusion: ")[1].split()[0])
        assert agree > 0.999


def test_bench_rays_bad_input():
    assert main(["bench", "rays", "--samples", "0"]) == 2


@pytest.mark.parametrize("argv", [["study", "bands", "--max-bands", "2"], ["study", "bands", "--probe-height", "8"],
                                  ["study", "epsilon", "--samples", "1"], ["study", "grazing", "--samples", "1"]])
def test_bad_study_arguments(tmp_path, capsys, argv):
    out = tmp_path / "out"
    assert main(argv + ["-o", str(out)]) == 2
    assert "prtbake: error: --" in capsys.readouterr().err
    assert not out.exists()  # nothing written on a bad argument
