"""prtbake.study.kit: the studies' shared writers and inputs."""

import sys

import pytest

from prtbake.errors import PrtbakeError
from prtbake.study import kit


def test_write_csv_formats_as_each_study_needs(tmp_path):
    rows = [[1, 0.123456789, float("nan"), "a"], [2, -float("inf"), 1e-20, ""]]
    p = kit.write_csv(tmp_path / "a.csv", ["i", "x", "y", "s"], rows)
    assert p.read_bytes() == b"i,x,y,s\r\n1,0.123457,nan,a\r\n2,-inf,1e-20,\r\n"
    kit.write_csv(tmp_path / "b.csv", ["i", "x"], [[1, 0.123456789]], digits=None, line_end="\n")
    assert (tmp_path / "b.csv").read_bytes() == b"i,x\n1,0.123456789\n"
    assert kit.read_csv(tmp_path / "a.csv")[1] == {"i": "2", "x": "-inf", "y": "1e-20", "s": ""}


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    p = tmp_path / "out.csv"
    p.write_text("old\n")

    def rows():
        yield [1]
        raise RuntimeError("the study failed half-way")

    with pytest.raises(RuntimeError):
        kit.write_csv(p, ["x"], rows())
    assert p.read_text() == "old\n"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.csv"]


def test_pyplot_without_matplotlib_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib → ImportError
    with pytest.raises(PrtbakeError, match=r"^study grazing needs matplotlib for its charts: pip install 'prtbake\[study\]'$"):
        kit.pyplot("grazing")


def test_data_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("PRTBAKE_DATA", str(tmp_path))
    assert kit.data_dir() == tmp_path
    monkeypatch.delenv("PRTBAKE_DATA")
    assert kit.data_dir().parts[-2:] == ("shared", "data")


def test_a_chart_that_fails_while_saving_leaves_nothing(tmp_path):
    class Broken:
        def savefig(self, path, **kw):
            with open(path, "wb") as f:
                f.write(b"\x89PNG half")
            raise OSError("disk full")

    p = tmp_path / "chart.png"
    with pytest.raises(OSError, match="disk full"):
        kit.save_figure(Broken(), p)
    assert list(tmp_path.iterdir()) == []


def test_pixel_yardstick_interpolates_as_render_does_and_measures_as_relative_rmse():
    """The yardstick's one interpolation per bake is `render`'s (same hits, same barycentric weights) and its
    error is `relative_rmse` of that render: the studies' per-pixel figures are `render --ground-truth`'s."""
    import numpy as np

    from prtbake.groundtruth import LUMINANCE
    from prtbake.pixeltruth import relative_rmse
    from prtbake.raycast import RayScene
    from prtbake.render import frame_mesh, render
    from prtbake.scenes import resolve_probe
    from prtbake.study.surface import box_on_floor

    mesh = box_on_floor()
    probe = resolve_probe("procedural:sky", n_bands=4, up="y", window="none", height=32).image
    gt = kit.pixel_yardstick(mesh, probe, size=(32, 24), samples=8, seed=3)
    assert gt.pixels == int(gt.truth.mask.sum()) > 0 and gt.samples == 8
    assert gt.noise == gt.truth.relative_noise
    rad = np.random.default_rng(5).uniform(0.1, 1.0, (mesh.n_vertices, 3))
    cam = frame_mesh(mesh.vertices, up=mesh.up, width=32, height=24)
    ref = render(RayScene(mesh.vertices, mesh.faces), mesh.faces, rad, cam)
    # render rounds its float64 sum to float32 (half an ulp, 2^-24 relative); the yardstick keeps float64 and
    # sums the same three products in another order (a few float64 ulps): 2^-23 relative covers both
    np.testing.assert_allclose(gt.image(rad), ref, rtol=2.0 ** -23, atol=0)
    # the same difference through relative_rmse: an error of 2^-23 relative in every pixel moves the figure by
    # at most that much of the truth's RMS, far below 1e-6 of a figure that is O(1) here
    assert abs(gt.error(rad) - relative_rmse(ref, gt.truth)) < 1e-6
    # no radiance at all differs grossly wherever the truth is lit beyond three of its own standard errors
    m = gt.truth.mask
    yt = gt.truth.image[m].astype(np.float64) @ LUMINANCE
    se = np.abs(gt.truth.half_difference[m].astype(np.float64) @ LUMINANCE)
    assert gt.gross_fraction(np.zeros_like(rad)) == np.mean(np.abs(yt) > 0.3 * np.abs(yt) + 3 * se)
    assert gt.gross_fraction(np.zeros_like(rad)) > 0.5
