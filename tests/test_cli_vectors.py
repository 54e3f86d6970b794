"""Vector flags take a leading minus sign in every command (``--rotate -60,20,0``, ``--eye -1,2,3``)."""

from __future__ import annotations

import json
import tracemalloc

import numpy as np
import pytest

from prtbake import lighting as L
from prtbake.cli import build_parser, join_negative_values, main, value_options


def _sphere_file(tmp_path):
    import trimesh

    from prtbake import __version__, sh
    from prtbake.transfer import SH_CONVENTION, TransferFile, mesh_hash, save_transfer

    m = trimesh.creation.icosphere(subdivisions=1)
    v = np.asarray(m.vertices, dtype=np.float64)
    f = np.asarray(m.faces, dtype=np.int64)
    n = v / np.linalg.norm(v, axis=1, keepdims=True)
    T = sh.rotate_zonal(sh.clamped_cosine_zonal(3), L.to_sh_frame(n, "y")) / np.pi
    meta = {"format": "prtbake-transfer", "format_version": 1, "n_bands": 3, "mode": "unshadowed",
            "bounces": 0, "samples": 0, "sampler": "exact", "seed": 0, "up": "y", "sh_convention": SH_CONVENTION,
            "prtbake_version": __version__, "mesh_hash": mesh_hash(v, f), "source": "test sphere"}
    tf = TransferFile(transfer=T.astype(np.float32), vertices=v, faces=f, normals=n,
                      albedo=np.ones((len(v), 3), np.float32), vertex_node=np.zeros(len(v), np.int64),
                      vertex_index=np.arange(len(v)), meta=meta)
    path = tmp_path / "t.npz"
    save_transfer(path, tf)
    return path


def test_every_vector_flag_is_a_value_option():
    opts = value_options(build_parser())
    assert {"--rotate", "--eye", "--target", "--probe", "-o", "--exposure"} <= opts
    assert "--probe-flip" not in opts and "--help" not in opts  # flags without a value are never joined


@pytest.mark.parametrize("argv,want", [
    (["relight", "t", "--rotate", "-60,20,0"], ["relight", "t", "--rotate=-60,20,0"]),
    (["render", "--eye", "-1,2,3", "--target", "-.02,0.1,0"], ["render", "--eye=-1,2,3", "--target=-.02,0.1,0"]),
    (["render", "--exposure", "-1e-3"], ["render", "--exposure=-1e-3"]),
    (["render", "--rotate", "--eye", "1,2,3"], ["render", "--rotate", "--eye", "1,2,3"]),   # an option is an option
    (["render", "--probe-flip", "-5,0,0"], ["render", "--probe-flip", "-5,0,0"]),          # no value to take
    (["render", "--rotate", "-x"], ["render", "--rotate", "-x"]),                          # not a number
    (["render", "--", "--rotate", "-1"], ["render", "--", "--rotate", "-1"]),              # after --: untouched
    (["render", "-o", "-1.png"], ["render", "-o-1.png"]),                                  # short option: attached
])
def test_join_negative_values(argv, want):
    assert join_negative_values(argv, value_options(build_parser())) == want


def test_relight_takes_negative_rotations_as_the_equals_form(tmp_path, capsys):
    path = _sphere_file(tmp_path)
    a, b = tmp_path / "a.npz", tmp_path / "b.npz"
    assert main(["relight", str(path), "--probe", "sun-sky", "--rotate", "-60,20,0", "-o", str(a)]) == 0
    assert main(["relight", str(path), "--probe", "sun-sky", "--rotate=-60,20,0", "-o", str(b)]) == 0
    assert main(["relight", str(path), "--probe", "sun-sky", "-o", str(tmp_path / "c.npz")]) == 0
    with np.load(a) as za, np.load(b) as zb, np.load(tmp_path / "c.npz") as zc:
        assert np.array_equal(za["radiance"], zb["radiance"])
        assert not np.array_equal(za["radiance"], zc["radiance"])  # the rotation was applied
        assert json.loads(str(za["meta"]))["rotate_deg"] == "-60,20,0"


def test_render_takes_negative_eye_target_and_rotation(tmp_path, capsys):
    path = _sphere_file(tmp_path)
    outs = []
    for style in ("space", "equals"):
        out = tmp_path / f"{style}.exr"
        args = [("--eye", "-1,2,3"), ("--target", "-0.02,0.1,0"), ("--rotate", "-60,20,0"), ("--exposure", "-1")]
        flat = [x for k, v in args for x in ((k, v) if style == "space" else (f"{k}={v}",))]
        assert main(["render", str(path), "--probe", "procedural:sky", "--size", "24x16", *flat, "-o", str(out)]) == 0
        outs.append(out.read_bytes())
    assert outs[0] == outs[1]
    assert "from eye [-1.0, 2.0, 3.0] towards [-0.02, 0.1, 0.0]" in capsys.readouterr().out


def test_view_parses_negative_vectors():
    args = build_parser().parse_args(join_negative_values(
        ["view", "t.npz", "--probe", "sun-sky", "--eye", "-1,2,3", "--target", "-0.02,0.1,0", "--rotate", "-60,20,0"],
        value_options(build_parser())))
    assert (args.eye, args.target, args.rotate) == ("-1,2,3", "-0.02,0.1,0", "-60,20,0")


# --- large probes: projection streams rows -------------------------------------------------
def test_projection_memory_stays_a_small_fraction_of_a_large_probe():
    """Peak traced allocation of project_probe on a 96 MiB float32 probe.

    A float64 copy of the image alone would be 2× its size (the projection
    used to peak at 2.25×); streaming 2^20 values at a time keeps the peak to
    a few 8 MiB blocks, so a fifth of the image is a bound with room, and
    memory, unlike time, does not depend on the machine's load.
    """
    img = np.full((2048, 4096, 3), 0.5, np.float32)
    img[:100] = 2.0
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        c = L.project_probe(img, 6)
        peak = tracemalloc.get_traced_memory()[1] - base
    finally:
        tracemalloc.stop()
    assert peak < 0.2 * img.nbytes, peak / img.nbytes
    assert np.isfinite(c).all()


@pytest.mark.parametrize("layout", ["latlong", "angular"])
def test_streamed_projection_is_the_direct_sum(layout):
    """An image of several 2^20-value blocks projects to the direct per-pixel sum (sh.project)."""
    from prtbake import sh

    H, W = (600, 1200) if layout == "latlong" else (840, 840)
    img = np.random.default_rng(12).uniform(size=(H, W, 3)).astype(np.float32)
    ours = L.project_probe(img, 4, layout=layout)
    d, w = L.probe_directions(H, W, layout)
    inside = w > 0
    ref = sh.project(d[inside], img[inside].astype(np.float64), w[inside], 4)
    # the same float64 products, summed in blocks and in another order: rounding only
    np.testing.assert_allclose(ours, ref, atol=1e-11 * np.abs(ref).max())
