"""The bake studies (pareto, scaling, auto) in their --quick form: files, and the trends they must show.

Errors are deterministic (every bake is seeded), so the error trends are
asserted exactly; timings are not (the machine is shared), so only trends
that hold with a wide margin are asserted (e.g. 64x the rays takes longer),
and exponents are checked against a sane range, not a tight value.
"""

import csv
import math

import numpy as np
import pytest

from prtbake.cli import main
from tolerances import BANDS_PROBE_RTOL

pytest.importorskip("matplotlib")

#: a log-log slope of bake time against rays (vertices or samples) in the quick
#: sweeps: at least this (fixed per-call costs flatten the small end) ...
RAY_EXPONENT_MIN = 0.3
#: ... and at most this (linear work plus noise on a shared 2-core machine)
RAY_EXPONENT_MAX = 1.5
#: relight is one BLAS product: its slope against vertices stays in this range over 10^3 … 10^5
RELIGHT_EXPONENT_RANGE = (0.3, 2.2)


def _rows(path):
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


@pytest.fixture(scope="module")
def pareto(tmp_path_factory):
    out = tmp_path_factory.mktemp("pareto")
    assert main(["study", "pareto", "--quick", "-o", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def scaling(tmp_path_factory):
    out = tmp_path_factory.mktemp("scaling")
    assert main(["study", "scaling", "--quick", "-o", str(out)]) == 0
    return out


@pytest.fixture(scope="module")
def auto(tmp_path_factory):
    out = tmp_path_factory.mktemp("auto")
    assert main(["study", "auto", "--quick", "-o", str(out)]) == 0
    return out


@pytest.mark.slow
def test_pareto_writes_its_outputs(pareto):
    for name in ("pareto.csv", "pareto_references.csv", "pareto_default.csv", "pareto.md", "pareto-transfer.png",
                 "pareto-relit.png"):
        assert (pareto / name).stat().st_size > 0, name


@pytest.mark.slow
def test_pareto_error_falls_with_samples_for_every_sampler(pareto):
    rows = [r for r in _rows(pareto / "pareto.csv") if r["samples"] != "auto"]
    groups = {}
    for r in rows:
        groups.setdefault((r["mesh"], r["mode"], r["sampler"]), []).append(r)
    assert {k[2] for k in groups} == {"uniform", "cosine", "stratified", "sobol"}
    assert {k[1] for k in groups} == {"shadowed", "interreflected"}
    for key, g in groups.items():
        g.sort(key=lambda r: int(r["samples"]))
        e = [float(r["transfer_rel_l2"]) for r in g]
        assert all(b < a for a, b in zip(e, e[1:])), (key, e)
        rr = [float(r["relit_vs_ref"]) for r in g]
        assert all(b < a for a, b in zip(rr, rr[1:])), (key, rr)


@pytest.mark.slow
def test_pareto_low_discrepancy_beats_random_and_default_is_marked(pareto):
    rows = _rows(pareto / "pareto.csv")
    at = {(r["mode"], r["sampler"]): float(r["transfer_rel_l2"]) for r in rows if r["samples"] == "256"}
    for mode in ("shadowed", "interreflected"):
        # a scrambled net / jittered grid converge faster than independent directions
        assert at[(mode, "sobol")] < at[(mode, "stratified")] < at[(mode, "cosine")] < at[(mode, "uniform")]
    assert sum(r["is_default"] == "True" for r in rows) == 2  # sobol 256 in each mode
    # the relit error against ground truth cannot fall below the converged reference's band-limit floor by
    # more than the ground truth's own noise
    refs = {r["mode"]: r for r in _rows(pareto / "pareto_references.csv")}
    floor = float(refs["shadowed"]["relit_floor_vs_gt"])
    noise = float(refs["shadowed"]["gt_noise"])
    for r in rows:
        if r["mode"] == "shadowed":
            assert float(r["relit_vs_gt"]) > floor - 3 * noise
    assert len(_rows(pareto / "pareto_default.csv")) == 4  # 2 modes x 2 error measures


@pytest.mark.slow
def test_scaling_time_grows_with_work_at_sane_exponents(scaling):
    rows = _rows(scaling / "scaling.csv")
    fits = {r["quantity"]: r for r in _rows(scaling / "scaling_fits.csv")}

    def series(sweep, key):
        pts = sorted((r for r in rows if r["sweep"] == sweep), key=lambda r: float(r[key]))
        return [float(r["time_median_s"]) for r in pts]

    s = series("samples", "samples")
    assert s[-1] > 2 * s[0]  # 64x the samples
    v = [float(r["time_median_s"]) for r in sorted((r for r in rows if r["sweep"] == "vertices"),
                                                    key=lambda r: int(r["baked_vertices"]))]
    assert v[-1] > v[0]  # 16x the baked vertices
    for q in ("bake time vs samples", "bake time vs baked vertices (fixed mesh)"):
        e = float(fits[q]["exponent"])
        assert RAY_EXPONENT_MIN < e < RAY_EXPONENT_MAX, (q, e)
    lo, hi = RELIGHT_EXPONENT_RANGE
    for q, r in fits.items():
        if q.startswith("relight time"):
            assert lo < float(r["exponent"]) < hi, (q, r["exponent"])
    # at fixed baked vertices, the time grows much slower than the triangle count
    assert float(fits["bake wall time vs triangles (fixed baked vertices)"]["exponent"]) < 1.0
    assert (scaling / "scaling.png").stat().st_size > 0


@pytest.mark.slow
def test_auto_choices_meet_their_tolerance(auto):
    srows = _rows(auto / "auto_samples.csv")
    assert srows
    for r in srows:
        # --samples auto meets its tolerance on the measured error ...
        assert float(r["auto_error"]) <= float(r["tol"]), r
        # ... and its cost against the cheapest fixed count that does is measured (the study reports the ratio)
        assert math.isfinite(float(r["cost_ratio"])) and float(r["cost_ratio"]) > 0
    brows = _rows(auto / "auto_bands.csv")
    assert brows
    for r in brows:
        measured = [float(r[f"measured_{n}"]) for n in range(1, 13)]
        baker = [float(r[f"baker_{n}"]) for n in range(1, 13)]
        # the measured truncation curve falls with bands (every 2 bands: odd bands of a cosine lobe vanish)
        assert all(measured[n + 2] < measured[n] for n in range(len(measured) - 2)), measured
        # the baker's curve (its probe bake, tail measured) follows the independently measured one
        np.testing.assert_allclose(baker, measured, rtol=BANDS_PROBE_RTOL)
        if r["baker_met_tol"] == "True":
            # what the baker promised holds on its own measure
            assert float(r["baker_error_at_chosen"]) <= float(r["tol"])
        # and the choice is the cheapest that meets tol on the measured curve, or none can and it says so
        assert r["passed"] == "True" or r["unreachable_said_so"] == "True", r


@pytest.mark.slow
def test_low_frequency_light_needs_fewer_bands_than_a_sun(auto):
    rows = {r["light"]: r for r in _rows(auto / "auto_light_bands.csv") if r["mesh"] == "sphere"}
    low, sun = rows["low-frequency"], rows["sun-lit"]
    assert int(low["bands_needed"]) < int(sun["bands_needed"])
    for n in range(2, 12):
        # from 2 bands on, the low-frequency light's relit truncation error is the smaller (at 1 band, DC
        # only, the two relative errors are not ordered)
        assert float(low[f"relit_trunc_{n}"]) < float(sun[f"relit_trunc_{n}"])


@pytest.mark.slow
def test_bands_auto_gives_a_low_frequency_scene_fewer_bands(auto):
    # --bands auto given the light (bake(light=...)): Pisa needs 3 bands on the sphere, Kerner 6
    rows = {r["light"]: r for r in _rows(auto / "auto_light_bands.csv") if r["mesh"] == "sphere"}
    assert int(rows["low-frequency"]["bands_auto_choice"]) < int(rows["sun-lit"]["bands_auto_choice"])


@pytest.mark.slow
def test_default_beats_naive_baseline_at_equal_rays(auto):
    # timing-free form of the "error 2x lower at equal time": at the same number of traced rays per
    # vertex (the study reports the timed factors; timed targets belong in benchmarks, not tests)
    rows = [r for r in _rows(auto / "auto_targets.csv") if r["setting"].startswith("default")]
    assert rows
    for r in rows:
        if r["metric"] == "transfer_rel_l2":
            assert float(r["error_factor_equal_rays"]) >= 2.0, r
        else:  # relit against ground truth: bounded by the default's 4-band floor, still lower than naive
            assert float(r["error_factor_equal_rays"]) > 1.0, r


@pytest.mark.parametrize("argv, message", [
    (["pareto", "--gt-samples", "5"], "--gt-samples must be even and at least 4 (two halves), got 5"),
    (["pareto", "--gt-size", "0x3"], "--gt-size must look like WxH"),
    (["auto", "--gt-samples", "2"], "--gt-samples must be even and at least 4 (two halves), got 2"),
    (["auto", "--gt-size", "big"], "--gt-size must look like WxH"),
])
def test_per_pixel_truth_flags_are_checked_before_any_work(argv, message, tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["study", *argv, "-o", str(out)]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("prtbake: error: ") and message in err[0]
    assert not out.exists() or not any(out.iterdir())
