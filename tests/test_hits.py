"""The interreflected bake's kept hit records: the same hits as a full closest-hit query, the same bytes kept or not."""

import numpy as np
import pytest

from prtbake import procedural
from prtbake.bake import bake
from prtbake.bake import hits as H
from prtbake.mesh import Mesh
from prtbake.raycast import RayScene


def _bumpy_sphere(rng, subdiv=2):
    import trimesh

    m = trimesh.creation.icosphere(subdivisions=subdiv)
    v = m.vertices * (1 + 0.2 * rng.random((len(m.vertices), 1)))
    return v, np.asarray(m.faces)


def _scene_mesh(coloured=True) -> Mesh:
    d = procedural.sphere_on_plane(3, 24)
    alb = d["albedo"].copy()
    if coloured:
        alb[: len(alb) // 2] = [0.9, 0.3, 0.2]
    return Mesh.from_arrays(d["vertices"], d["faces"], d["normals"], alb)


def test_front_hits_are_intersects_front_hits():
    """front_hits_internal keeps exactly the rays, triangles and u, v that intersect_internal marks front."""
    rng = np.random.default_rng(12345)
    v, f = _bumpy_sphere(rng)
    s = RayScene(v, f)
    # rays from inside and outside the sphere: front and back hits and misses all occur
    o = rng.normal(size=(4000, 3)) * rng.choice([0.3, 2.0], size=(4000, 1))
    d = rng.normal(size=(4000, 3))
    o32, d32 = s.to_internal(o), np.ascontiguousarray(d, dtype=np.float32)
    full = s.intersect_internal(o32, d32)
    lean = s.front_hits_internal(o32, d32)
    assert full.front.any() and (full.hit & ~full.front).any() and (~full.hit).any()
    assert np.array_equal(lean.hit, full.hit)
    assert np.array_equal(lean.good, np.flatnonzero(full.front))
    assert np.array_equal(lean.prim, full.prim[full.front])
    # Hits widens Embree's float32 u, v to float64: the lean float32 values are the same numbers
    assert np.array_equal(lean.u.astype(np.float64), full.u[full.front])
    assert np.array_equal(lean.v.astype(np.float64), full.v[full.front])
    empty = s.front_hits_internal(np.zeros((0, 3), np.float32), np.zeros((0, 3), np.float32))
    assert empty.hit.shape == (0,) and empty.good.shape == (0,)


@pytest.mark.parametrize("kw", [dict(samples=32, bounces=2), dict(samples=32, bounces=1, n_bands="auto")])
def test_kept_and_retraced_hits_give_the_same_bytes(monkeypatch, kw):
    """A bake whose store keeps no chunk (every bounce traces again) equals one that keeps them all, bit for bit."""
    from prtbake.bake import bounces

    traced = []
    real = bounces.trace_records

    def counting(plan, k, *a):
        traced.append(k)
        return real(plan, k, *a)

    monkeypatch.setattr(bounces, "trace_records", counting)
    mesh = _scene_mesh()
    kept = bake(mesh, mode="interreflected", seed=4, workers=2, **kw)
    assert traced == []  # every bounce gathered at the direct pass's kept hits
    monkeypatch.setattr(H, "HIT_STORE_BYTES", 0)
    again = bake(mesh, mode="interreflected", seed=4, workers=2, **kw)
    n_chunks = len(set(traced))
    assert n_chunks > 1 and len(traced) == n_chunks * kw["bounces"]
    assert kept.transfer.tobytes() == again.transfer.tobytes()
    # each ray of the estimate counts once, whether a bounce kept it or traced it again
    assert kept.meta["rays"] == again.meta["rays"]


def test_store_keeps_within_its_budget():
    rec = H.BatchHits(0, np.arange(4), 3, np.arange(5, dtype=np.int32), np.zeros(5, np.int32),
                      np.zeros(5, np.float32), np.zeros(5, np.float32))
    store = H.HitStore(budget=rec.nbytes * 2)
    assert store.put(0, [rec]) and store.put(1, [rec])
    assert not store.put(2, [rec])  # over the budget: not kept (that chunk is traced again)
    assert not store.put(0, [rec])  # already kept
    assert store.get(2) is None and store.get(0)[0] is rec and len(store) == 2
    assert store.used == 2 * rec.nbytes
