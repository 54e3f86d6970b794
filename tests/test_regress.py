"""Regression images: the bundled scenes against their goldens, and what the comparison catches."""

import json
import shutil

import numpy as np
import pytest

from prtbake.cli import main
from prtbake.regress import compare_images, golden_dir, regress, render_scene
from prtbake.relight import rotation_matrix
from prtbake.scenes import DEFAULTS, list_scenes, load_scene, scenes_dir

SCENES = list_scenes()
TOL = DEFAULTS["regress"]


@pytest.fixture(scope="module")
def sphere():
    return load_scene(scenes_dir() / "sphere.toml")


@pytest.fixture(scope="module")
def sphere_render(sphere):
    return render_scene(sphere, workers=2)


# ----------------------------------------------------------------------------
# the metrics
# ----------------------------------------------------------------------------
def test_metrics_are_what_they_say():
    g = np.ones((10, 10, 3))
    a = g.copy()
    a[0, 0] = 2.0  # one pixel off by 100 %
    c = compare_images(a, g, rel_rmse=1.0, pixel_tol=0.05, max_bad_fraction=0.0)
    assert c.rel_rmse == pytest.approx(np.sqrt(3 / 300))
    assert c.bad_fraction == pytest.approx(0.01) and c.max_abs == 1.0 and not c.passed
    assert compare_images(a, g, rel_rmse=1.0, pixel_tol=0.05, max_bad_fraction=0.01).passed
    assert not compare_images(a, g, rel_rmse=0.05, pixel_tol=0.05, max_bad_fraction=0.01).passed
    # black pixels: the bound has a floor of 1 % of the mean, so tiny absolute noise passes
    z = np.zeros((4, 4, 3))
    z[0, 0] = 1.0
    b = z + 1e-6
    assert compare_images(b, z, rel_rmse=1.0, pixel_tol=0.05, max_bad_fraction=0.0).bad_fraction == 0
    with pytest.raises(ValueError, match="same shape"):
        compare_images(np.zeros((4, 4, 3)), np.zeros((4, 5, 3)), rel_rmse=1, pixel_tol=1, max_bad_fraction=1)


# ----------------------------------------------------------------------------
# the bundled scenes
# ----------------------------------------------------------------------------
def test_every_scene_has_its_goldens_and_a_record():
    manifest = json.loads((golden_dir() / "manifest.json").read_text())
    for p in SCENES:
        s = load_scene(p)
        for view in s.view_names():
            name = f"{s.name}__{view}"
            assert (golden_dir() / f"{name}.exr").is_file(), name
            rec = manifest["images"][name]
            assert rec["scene"] == f"scenes/{p.name}" and rec["size"] == s.camera["size"]
            assert rec["command"].startswith("prtbake regress --update")


@pytest.mark.slow
def test_regress_passes_on_every_bundled_scene(tmp_path):
    res = regress(SCENES, failures=tmp_path, log=lambda *a: None)
    assert res.passed, [c.summary() for c in res.comparisons if not c.passed] + [str(m) for m in res.missing]
    assert len(res.comparisons) == sum(len(load_scene(p).rotations) for p in SCENES)
    assert not any(tmp_path.iterdir())


def test_a_rerun_and_another_worker_count_are_bit_identical(sphere, sphere_render):
    again = render_scene(sphere, workers=1)
    for a, b in zip(sphere_render.images, again.images):
        assert np.array_equal(a, b)
        assert compare_images(a, b, rel_rmse=TOL["rel_rmse"], pixel_tol=TOL["pixel_tol"],
                              max_bad_fraction=TOL["max_bad_fraction"]).rel_rmse == 0.0


def _mesh_only_differs(scene, **render_kwargs):
    """Every view of the relit mesh alone (black background) fails the scene's tolerances."""
    ref = render_scene(scene, background=False)
    other = render_scene(scene, background=False, **render_kwargs)
    r = scene.regress
    return all(not compare_images(a, b, rel_rmse=r["rel_rmse"], pixel_tol=r["pixel_tol"],
                                  max_bad_fraction=r["max_bad_fraction"]).passed
               for a, b in zip(other.images, ref.images))


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_a_probe_turned_by_10_degrees_fails(path, tmp_path):
    turn = rotation_matrix(10.0, 0.0, 0.0)
    res = regress([path], failures=tmp_path, log=lambda *a: None, render_kwargs={"rotation_offset": turn})
    assert not res.passed and all(not c.passed for c in res.comparisons)
    # the failure files are there: image, reference, difference (EXR and PNG)
    names = {p.name for p in tmp_path.iterdir()}
    for c in res.comparisons:
        for kind in ("image", "reference", "diff"):
            assert f"{c.name}.{kind}.exr" in names and f"{c.name}.{kind}.png" in names
    # and the relit mesh alone gives it away, not only the background
    assert _mesh_only_differs(load_scene(path), rotation_offset=turn)


@pytest.mark.parametrize("path", SCENES, ids=[p.stem for p in SCENES])
def test_a_bake_without_the_shadow_term_fails(path, tmp_path):
    res = regress([path], failures=tmp_path, log=lambda *a: None,
                  render_kwargs={"bake_overrides": {"mode": "unshadowed"}})
    assert not res.passed and all(not c.passed for c in res.comparisons)
    assert _mesh_only_differs(load_scene(path), bake_overrides={"mode": "unshadowed"})


@pytest.mark.parametrize("name", ["sphere", "rock", "room"])
def test_the_ground_truth_check_needs_no_goldens(name):
    """The SH-vs-per-pixel-truth bound passes for the scene's bake and fails without the shadow term
    (the room's truth is a path tracer with the scene's bounce)."""
    from prtbake.regress import ground_truth_check

    s = load_scene(scenes_dir() / f"{name}.toml")
    assert s.regress["gt_rel_rmse"] is not None
    ok = ground_truth_check(render_scene(s))
    bad = ground_truth_check(render_scene(s, bake_overrides={"mode": "unshadowed"}))
    assert ok.passed and not bad.passed, (ok.summary(), bad.summary())


def test_cli_update_then_compare_then_fail(tmp_path, capsys):
    gold, fails = tmp_path / "golden", tmp_path / "fails"
    base = ["regress", "--scene", "knot", "--golden", str(gold), "--failures", str(fails)]
    assert main(base) == 1  # no goldens yet
    assert "no golden image" in capsys.readouterr().out
    assert main(base + ["--update"]) == 0
    rec = json.loads((gold / "manifest.json").read_text())["images"]
    assert set(rec) == {"knot__rot0", "knot__pitch40"}
    assert main(base) == 0
    assert "2 passed, 0 failed" in capsys.readouterr().out
    # a golden that does not match: exit 1 and failure files
    shutil.copy(gold / "knot__pitch40.exr", gold / "knot__rot0.exr")
    assert main(base) == 1
    assert (fails / "knot__rot0.diff.exr").is_file()
    assert main(["regress", "--scene", "nope"]) == 2


def test_demo_writes_frames_a_contact_sheet_and_a_ground_truth(tmp_path, capsys):
    from PIL import Image

    from prtbake.image import read_exr
    from prtbake.transfer import load_transfer

    out = tmp_path / "demo"
    assert main(["demo", "-o", str(out), "--frames", "3", "--size", "48x36", "--gt-samples", "32", "--quiet"]) == 0
    printed = capsys.readouterr().out
    frames = sorted(out.glob("frame0?_yaw*.exr"))
    assert [f.name for f in frames] == ["frame00_yaw000.exr", "frame01_yaw120.exr", "frame02_yaw240.exr"]
    imgs = [read_exr(f) for f in frames]
    assert all(i.shape == (36, 48, 3) for i in imgs) and not np.array_equal(imgs[0], imgs[1])
    assert np.asarray(Image.open(out / "contact_sheet.png")).shape[2] == 3
    assert (out / "frame00_ground_truth.exr").is_file()
    assert load_transfer(out / "transfer.npz").n_bands == load_scene(scenes_dir() / "sphere.toml").bake["bands"]
    # the demo splits the sky's sun out of SH (visibility maps) and reports SH alone beside it
    assert "SH + sun relighting" in printed and "SH alone" in printed and "prtbake relight" in printed and str(out / "contact_sheet.png") in printed
    assert main(["demo", "-o", str(out), "--scene", "nope"]) == 2
    assert main(["demo", "-o", str(out), "--frames", "0"]) == 2


def test_a_checkout_reads_and_updates_its_own_folders(tmp_path):
    from pathlib import Path

    from prtbake import bundled

    root = Path(__file__).resolve().parents[1]
    assert bundled.checkout_root() == root
    assert scenes_dir() == root / "scenes" and golden_dir() == root / "tests" / "golden"
    assert bundled.checkout_folder("golden", "regress --update", "--golden DIR") == root / "tests" / "golden"


def test_an_installed_copy_refuses_to_rewrite_its_goldens_without_a_folder(tmp_path, monkeypatch, capsys):
    """A wheel's goldens belong to the installation: --update asks for --golden (the wheel itself: .ci/run)."""
    from prtbake import bundled

    # the installed layout: the package carries its own copy (here, the checkout's folders stand in for it)
    copies = {"scenes": scenes_dir(), "golden": golden_dir()}
    monkeypatch.setattr(bundled, "_packaged", copies.get)
    assert bundled.checkout_root() is None and scenes_dir() == copies["scenes"]
    monkeypatch.chdir(tmp_path)
    before = {p.name: p.read_bytes() for p in golden_dir().iterdir()}
    assert main(["regress", "--update", "--scene", "sphere"]) == 2
    err = capsys.readouterr().err
    assert err.startswith("prtbake: error: regress --update rewrites the golden images of a source checkout")
    assert err.endswith("give --golden DIR to write them elsewhere\n") and err.count("\n") == 1
    assert main(["regress", "--regenerate-assets", "--scene", "sphere"]) == 2
    assert "--regenerate-assets rewrites the scenes" in capsys.readouterr().err
    assert {p.name: p.read_bytes() for p in golden_dir().iterdir()} == before
    assert main(["regress", "--update", "--scene", "sphere", "--golden", str(tmp_path / "g")]) == 0
    assert sorted(p.name for p in (tmp_path / "g").iterdir()) == ["manifest.json", "sphere__rot0.exr",
                                                                   "sphere__yaw150.exr"]
    rec = json.loads((tmp_path / "g" / "manifest.json").read_text())["images"]["sphere__rot0"]
    assert rec["scene"] == "scenes/sphere.toml" and rec["git_commit"] is None
