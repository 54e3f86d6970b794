"""``bake(visibility=...)`` / ``bake --visibility``: the traced visibility maps, their determinism and checks."""

import math

import numpy as np
import pytest

from prtbake.bake import bake, sh_frame_matrix
from prtbake.cli import main
from prtbake.errors import PrtbakeError
from prtbake.mesh import Mesh
from prtbake.transfer import load_transfer
from prtbake.visibility import cell_directions

trimesh = pytest.importorskip("trimesh")


def _bumpy(seed=0, subdiv=3):
    rng = np.random.default_rng(seed)
    s = trimesh.creation.icosphere(subdivisions=subdiv)
    return s.vertices * (1 + 0.3 * rng.random((len(s.vertices), 1))), s.faces


def _ball_over_floor(radius=0.5, height=1.5, subdiv=4):
    """A 21 x 21 floor grid in the plane y = 0 (normals +y) and an icosphere of ``radius`` at height ``height``."""
    g = np.linspace(-2.0, 2.0, 21)
    xx, zz = np.meshgrid(g, g)
    fv = np.stack([xx.ravel(), np.zeros(xx.size), zz.ravel()], axis=1)
    i = np.arange(20)
    a = (i[:, None] * 21 + i[None, :]).ravel()
    ff = np.concatenate([np.stack([a, a + 21, a + 1], 1), np.stack([a + 1, a + 21, a + 22], 1)])
    ball = trimesh.creation.icosphere(subdivisions=subdiv, radius=radius)
    v = np.concatenate([fv, ball.vertices + [0.0, height, 0.0]])
    f = np.concatenate([ff, ball.faces + len(fv)])
    n = np.concatenate([np.tile([0.0, 1.0, 0.0], (len(fv), 1)), ball.vertex_normals])
    return Mesh.from_arrays(v, f, normals=n, up="y"), len(fv)


@pytest.mark.parametrize("res", [24, 64])  # every cell traced; coarse to fine
def test_maps_see_the_ball_from_the_floor(res):
    """Each floor vertex's map: cells towards the ball are occluded, the rest of the upper hemisphere open.

    The ball subtends a cone of half-angle asin(r / d) from a floor point at
    distance d from its centre; cells whose centre is more than ``margin``
    inside or outside that cone must read 0 or 1.  margin covers the
    icosphere's faceting (subdivision 4: its faces sit at most 1 − cos(π/80)
    of the radius inside the sphere, 0.1 % of r, far below) and the ray
    origins' offset (1e-4 of the scene), so 0.01 rad is ample and still
    tests every cell more than a hundredth of a radian from the silhouette.
    At 64 cells a side the pass is coarse to fine: the ball's cone (at least
    0.17 rad from every floor vertex) spans more than one coarse spacing
    (2 cells, 0.11 rad), so no cell of it may be filled from open samples.
    """
    mesh, n_floor = _ball_over_floor()
    tf = bake(mesh, samples=16, seed=1, workers=1, visibility=res)
    assert tf.visibility.res == res and tf.meta["visibility"]["res"] == res
    vis = tf.visibility.unpack()[:n_floor]
    world = cell_directions(res) @ sh_frame_matrix("y")  # SH-frame cells as world directions
    centre = np.array([0.0, 1.5, 0.0])
    margin = 0.01
    checked = 0
    for p, row in zip(mesh.vertices[:n_floor], vis):
        to_c = centre - p
        d = np.linalg.norm(to_c)
        half = math.asin(0.5 / d)
        ang = np.arccos(np.clip(world @ (to_c / d), -1, 1))
        up = world[:, 1]
        inside = ang < half - margin
        outside = (ang > half + margin) & (up > 0.02)  # a ray grazing the floor may hit its own grid
        assert not row[inside].any()
        assert row[outside].all()
        assert not row[up < 0].any()  # below the tangent plane: stored occluded, not traced
        checked += inside.sum()
    assert checked > 0  # some floor vertices do see the ball in some cell
    # the transfer itself is the bake's without maps, bit for bit
    np.testing.assert_array_equal(tf.transfer, bake(mesh, samples=16, seed=1, workers=1).transfer)
    assert "visibility" not in bake(mesh, samples=16, seed=1, workers=1).meta


@pytest.mark.parametrize("kw, res", [(dict(), 16), (dict(mode="interreflected", bounces=1), 16), (dict(), 64)])
def test_maps_bit_identical_for_any_worker_count(kw, res):
    v, f = _bumpy(1, 3)  # 642 vertices: two chunks
    m = Mesh.from_arrays(v, f, albedo=[0.8, 0.6, 0.4], up="z")
    a = bake(m, seed=9, workers=1, samples=32, visibility=res, **kw)
    b = bake(m, seed=9, workers=2, samples=32, visibility=res, **kw)
    np.testing.assert_array_equal(a.visibility.bits, b.visibility.bits)
    np.testing.assert_array_equal(a.transfer, b.transfer)
    assert a.visibility.bits.any() and not a.visibility.bits.all()  # a bumpy ball shadows itself somewhere
    assert a.meta["visibility"]["rays"] > 0


@pytest.mark.parametrize("step", [2, 4])
def test_coarse_to_fine_matches_the_full_trace_with_fewer_rays(step):
    """The coarse-to-fine pass against every cell traced, on the ball over the floor at 64 cells a side.

    The scene has no occluder narrower than the coarse spacing (the ball's
    cone is at least 0.17 rad wide, the floor a half-space; 4 cells are
    0.22 rad), so a cell may differ only where the tangent plane's edge
    leaves a block without a sample to compare: near the horizon.  Each
    row's differing cells must be within 2 coarse spacings of a cell below
    the tangent plane, and the pass must trace under half the full trace's
    rays (a quarter or a sixteenth of the cells, plus the ball's silhouette
    and the horizon's blocks).
    """
    from prtbake.bake.geometry import unique_vertices
    from prtbake.bake.plan import make_plan
    from prtbake.bake.settings import make_settings
    from prtbake.bake.vismap import coarse_step, vismap_chunk

    res = 64
    assert coarse_step(res) == 4  # the default's pass
    mesh, _ = _ball_over_floor(subdiv=3)
    rep, inverse = unique_vertices(mesh)
    st = make_settings(4, "shadowed", None, 16, "sobol", 0, 0.05, 1, "y", visibility=res)
    plan = make_plan(mesh, st, rep, inverse=inverse)
    world = cell_directions(res) @ sh_frame_matrix("y")
    rays = {1: 0, step: 0}
    for k in range(plan.n_chunks):
        full, fast = vismap_chunk(plan, k, step=1), vismap_chunk(plan, k, step=step)
        np.testing.assert_array_equal(full.ids, fast.ids)
        rays[1] += full.stats.rays
        rays[step] += fast.stats.rays
        a = np.unpackbits(full.bits, axis=1, count=res * res).astype(bool)
        b = np.unpackbits(fast.bits, axis=1, count=res * res).astype(bool)
        up = plan.frames[full.ids][:, :, 2] @ world.T  # cos of each cell to the vertex's normal
        for row_a, row_b, cos in zip(a, b, up):
            bad = np.flatnonzero(row_a != row_b)
            if len(bad):
                below = world[cos <= 0]
                # the angle from each differing cell to the nearest cell below the tangent plane
                gap = np.arccos(np.clip((world[bad] @ below.T).max(axis=1), -1.0, 1.0))
                assert gap.max() < 2 * step * math.sqrt(4 * math.pi) / res
    assert rays[step] < 0.5 * rays[1]


def test_checkpoint_resume_keeps_the_maps(tmp_path):
    v, f = _bumpy(2, 3)
    m = Mesh.from_arrays(v, f, up="z")
    ref = bake(m, seed=3, workers=1, samples=16, visibility=12)
    folder = tmp_path / "chunks"
    calls = []

    def stop_in_vismap(done, total):
        calls.append(done)
        if done == total - 1:  # the last chunk of the vismap pass is left undone
            raise KeyboardInterrupt

    with pytest.raises(KeyboardInterrupt):
        bake(m, seed=3, workers=1, samples=16, visibility=12, checkpoint=folder, progress=stop_in_vismap)
    assert any(p.name.startswith("vismap-") for p in folder.iterdir())
    got = bake(m, seed=3, workers=1, samples=16, visibility=12, checkpoint=folder, resume=True)
    np.testing.assert_array_equal(got.visibility.bits, ref.visibility.bits)
    np.testing.assert_array_equal(got.transfer, ref.transfer)
    assert got.meta["timing"]["chunks_resumed"] > 0
    # another resolution is another bake: refused, naming it
    with pytest.raises(PrtbakeError, match="visibility"):
        bake(m, seed=3, workers=1, samples=16, visibility=16, checkpoint=folder, resume=True)


def test_api_refuses_bad_visibility():
    v, f = _bumpy(0, 1)
    m = Mesh.from_arrays(v, f, up="z")
    with pytest.raises(ValueError, match="visibility"):
        bake(m, visibility="sometimes")
    with pytest.raises(ValueError, match="between 4 and 90"):
        bake(m, visibility=91)
    with pytest.raises(TypeError, match="integer"):
        bake(m, visibility=16.0)
    with pytest.raises(ValueError, match="traced mode"):
        bake(m, mode="unshadowed", visibility=16)


@pytest.fixture
def small_obj(tmp_path):
    v, f = _bumpy(0, 1)
    p = tmp_path / "m.obj"
    trimesh.Trimesh(v, f, process=False).export(p)
    return p


@pytest.mark.parametrize("args, msg", [
    (["--visibility", "sometimes"], "--visibility must be 'auto', 'off' or a resolution N, got 'sometimes'"),
    (["--visibility", "3"], "--visibility must be between 4 and 90 (or 'auto' or 'off'), got 3"),
    (["--visibility", "91"], "--visibility must be between 4 and 90 (or 'auto' or 'off'), got 91"),
    (["--visibility", "16", "--mode", "unshadowed"], "--visibility needs --mode shadowed or interreflected"),
])
def test_cli_refuses_bad_visibility(small_obj, tmp_path, capsys, args, msg):
    out = tmp_path / "o.npz"
    assert main(["bake", str(small_obj), "-o", str(out), "--quiet", *args]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("prtbake: error: ") and msg in err[0]
    assert not out.exists()


@pytest.mark.parametrize("suffix", [".npz", ".glb"])
def test_cli_bakes_and_stores_the_maps(small_obj, tmp_path, suffix):
    out = tmp_path / f"o{suffix}"
    assert main(["bake", str(small_obj), "-o", str(out), "--quiet", "--samples", "16", "--visibility", "8"]) == 0
    tf = load_transfer(out)
    assert tf.visibility is not None and tf.visibility.res == 8
    assert tf.visibility.bits.shape == (len(tf.vertices), 8)
    # a bumpy ball sees the sky along its own normal at most vertices, and nothing straight into itself
    n_sh = tf.normals @ sh_frame_matrix("y").T
    along = np.array([tf.visibility.lookup(n, 0.0, index=[i])[0] for i, n in enumerate(n_sh)])
    into = np.array([tf.visibility.lookup(-n, 0.0, index=[i])[0] for i, n in enumerate(n_sh)])
    assert np.median(along) > 0.5 and into.max() == 0.0
