"""The coarse-to-fine map pass (prtbake.bake.vismap) against its definition written out over the full grid.

The pass works level by level on lattices of cells; this test restates the
rule of docs/visibility.md on the whole ``res × res`` grid with plain
boolean masks (every ray traced up front, the traced bit of a cell being
its ray's answer whatever else is traced, since Embree answers each ray on
its own) and asks for the same bytes and the same ray count.  Bits are
compared exactly: both sides read the same Embree answers and the same
tangent-plane test, so there is no arithmetic between them to round.
"""

import numpy as np
import pytest

from prtbake.bake.geometry import unique_vertices
from prtbake.bake.plan import chunk_ids, make_plan
from prtbake.bake.settings import make_settings
from prtbake.bake.vismap import coarse_step, vismap_chunk
from prtbake.visibility import cell_directions, wrap_cell

pytest.importorskip("trimesh")

from test_bake_vismap import _ball_over_floor, _bumpy  # noqa: E402
from prtbake.mesh import Mesh  # noqa: E402


def _near(flags, res, s):
    """Whether any of the 3 × 3 blocks around each block is set, neighbours found by folding each step of s."""
    K, nb, _ = flags.shape
    bv, bu = np.meshgrid(np.arange(nb), np.arange(nb), indexing="ij")
    out = np.zeros_like(flags)
    for dv in (-1, 0, 1):
        for du in (-1, 0, 1):
            tu, tv = wrap_cell((bu + du) * s, (bv + dv) * s, res)
            nbr = (np.clip(tv, 0, res - 1) // s) * nb + np.clip(tu, 0, res - 1) // s
            out |= flags.reshape(K, -1)[:, nbr.ravel()].reshape(K, nb, nb)
    return out


def _definition(plan, k, step):
    """(packed bits, rays) of chunk k by the rule over the full grid (module docstring)."""
    res = plan.st.visibility
    ids = chunk_ids(plan, k)
    world32 = np.ascontiguousarray(cell_directions(res) @ plan.P, dtype=np.float32)
    normals32 = plan.frames[ids][:, :, 2].astype(np.float32)
    above = (normals32 @ world32.T > 0).reshape(-1, res, res)  # the pass's own test, the same product
    K = len(ids)
    o = np.repeat(plan.origins32[ids], res * res, axis=0)
    d = np.ascontiguousarray(np.tile(world32, (K, 1)))
    traced = ~plan.scene.occluded_internal(o, d).reshape(K, res, res) & above
    vis = np.zeros_like(above)
    vis[:, ::step, ::step] = traced[:, ::step, ::step]
    rays = int(above[:, ::step, ::step].sum())
    s = step
    while s > 1:
        h = s // 2
        known, val = above[:, ::s, ::s], vis[:, ::s, ::s].copy()
        mixed = (_near(known & val, res, s) & _near(known & ~val, res, s)) | ~known
        fill = val & ~mixed
        for dv, du in ((0, h), (h, 0), (h, h)):
            todo = above[:, dv::s, du::s]
            nv, nu = todo.shape[1:]
            trace = todo & mixed[:, :nv, :nu]
            rays += int(trace.sum())
            vis[:, dv::s, du::s] = np.where(trace, traced[:, dv::s, du::s], todo & fill[:, :nv, :nu])
        s = h
    return np.packbits(vis.reshape(K, -1), axis=1), rays


def _plan(mesh, res):
    rep, inverse = unique_vertices(mesh)
    st = make_settings(4, "shadowed", None, 16, "sobol", 0, 0.05, 1, mesh.up, visibility=res)
    return make_plan(mesh, st, rep, inverse=inverse)


@pytest.mark.parametrize("res, bumpy", [(64, True), (48, False), (90, False)])
def test_levels_give_the_definitions_bytes(res, bumpy):
    """Ball over a floor (occluders, horizon), and at 64 a bumpy ball (self-shadowing bumps).

    The default steps: 4 at 64 and 90, 2 at 48.  90 cells with a step of 4
    leave the last block row and column cut by the map's edge (23 blocks of
    4 cells cover 92), the case the pass pads.
    """
    step = coarse_step(res)
    floor, _ = _ball_over_floor(subdiv=2)
    v, f = _bumpy(subdiv=2)
    for mesh in (floor, Mesh.from_arrays(v, f, up="y"))[:1 + bumpy]:
        plan = _plan(mesh, res)
        for k in range(plan.n_chunks):
            got = vismap_chunk(plan, k, step=step)
            want, rays = _definition(plan, k, step)
            np.testing.assert_array_equal(got.bits, want)
            assert got.stats.rays == rays
