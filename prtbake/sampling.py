"""Direction sampling for Monte-Carlo integration over the sphere and hemisphere.

Every sampler returns unit directions with their probability density (per
unit solid angle) in a *local* frame whose +z is the surface normal:

==============  ===========================================  ===================
name            what                                         pdf(ω)
==============  ===========================================  ===================
``uniform``     uniform on the whole sphere                   1 / 4π
``cosine``      cosine-weighted hemisphere, independent       cos θ / π
                uniform points through the concentric map
``stratified``  cosine-weighted hemisphere from a jittered    cos θ / π
                nx × ny grid on the square (nx·ny = n)
``sobol``       cosine-weighted hemisphere from the first two cos θ / π
                Sobol dimensions, Owen-scrambled
==============  ===========================================  ===================

The square-to-hemisphere maps (:data:`SQUARE_MAP`, chosen by measurement):
Shirley & Chiu's concentric square-to-disk map (J. Graphics Tools 2(3),
1997), which keeps a jittered grid's strata compact, or the polar map
(r = √u₀, φ = 2πu₁), smooth away from the pole, under which an
Owen-scrambled net keeps its higher rate; both followed by Malley's method
(z = √(1 − x² − y²)).

Owen scrambling (nested uniform scrambling, Owen 1995) flips bit k of a
coordinate with a random bit that depends only on the k more significant
bits: every node of the binary tree of elementary intervals gets its own
independent flip.  The random bits come from a 64-bit integer hash
(SplitMix64's finaliser) of (seed, dimension, level, prefix), so a
scramble is a pure function of its seed.  Scrambling keeps Sobol's net
property: each block of 2^m consecutive points (aligned at a multiple of
2^m) has exactly one point in every elementary interval of area 2^−m.
Owen-scrambled nets integrate smooth 2-D integrands with RMS error
O(n^−3/2) (Owen 1997), jittered grids O(n^−1) and independent points
O(n^−1/2); for a discontinuous integrand (visibility) the first two drop
to O(n^−3/4).

Every function that draws random numbers takes ``rng``: a
``numpy.random.Generator``, a seed, or None (fresh entropy).
"""

from __future__ import annotations

import math

import numpy as np

from .validate import check_int

__all__ = [
    "SAMPLERS",
    "HEMISPHERE_SAMPLERS",
    "as_generator",
    "uniform_sphere",
    "uniform_sphere_pdf",
    "cosine_hemisphere",
    "cosine_hemisphere_pdf",
    "square_to_cosine_hemisphere",
    "square_to_uniform_sphere",
    "concentric_disk",
    "stratified_square",
    "grid_shape",
    "sobol_2d",
    "owen_scramble",
    "sample_directions",
]

#: every sampler name :func:`sample_directions` accepts
SAMPLERS = ("uniform", "cosine", "stratified", "sobol")
#: the cosine-weighted ones (pdf cos θ / π, never below the horizon)
HEMISPHERE_SAMPLERS = ("cosine", "stratified", "sobol")

#: square-to-hemisphere map per sampler, chosen by measured RMS error
#: (tests/test_sampling.py, 40 seeds, n = 64 … 4096, smooth integrand
#: e^(x + y/2) cos θ): jittered grid through the concentric map 5.8e-4 at
#: n = 4096 (polar 9.9e-4), both O(n^−1); scrambled Sobol through the polar
#: map O(n^−1.45), 4.7e-5 (concentric O(n^−1.19), 8.7e-5).
SQUARE_MAP = {"cosine": "concentric", "stratified": "concentric", "sobol": "polar"}

_U64 = np.uint64
_MASK32 = np.uint64(0xFFFFFFFF)
#: 2⁻³² turns a 32-bit integer coordinate into [0, 1)
_INV_2_32 = 1.0 / 4294967296.0


def as_generator(rng) -> np.random.Generator:
    """A ``numpy.random.Generator`` from a Generator, an int seed, a SeedSequence or None."""
    if isinstance(rng, np.random.Generator):
        return rng
    if rng is None or isinstance(rng, (int, np.integer, np.random.SeedSequence)):
        return np.random.default_rng(rng)
    raise TypeError(f"rng must be a numpy Generator, an int seed or None, got {type(rng).__name__}")


def _count(n, name="n") -> int:
    return check_int(n, name, at_least=0)


# ----------------------------------------------------------------------------
# maps from the unit square
# ----------------------------------------------------------------------------
def _as_square(u) -> np.ndarray:
    u = np.asarray(u, dtype=np.float64)
    if u.ndim != 2 or u.shape[1] != 2:
        raise ValueError(f"u must have shape (n, 2), got {u.shape}")
    return u


def concentric_disk(u) -> np.ndarray:
    """Shirley–Chiu concentric map of (n, 2) points in [0, 1)² to the unit disk, (n, 2).

    >>> concentric_disk(np.array([[0.5, 0.5], [1.0, 0.5]])).tolist()
    [[0.0, 0.0], [1.0, 0.0]]
    """
    u = _as_square(u)
    a = 2.0 * u[:, 0] - 1.0
    b = 2.0 * u[:, 1] - 1.0
    first = np.abs(a) > np.abs(b)
    with np.errstate(divide="ignore", invalid="ignore"):
        r = np.where(first, a, b)
        phi = np.where(first, (np.pi / 4) * (b / a), (np.pi / 2) - (np.pi / 4) * (a / b))
    phi = np.where((a == 0) & (b == 0), 0.0, phi)
    return np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)


def square_to_cosine_hemisphere(u, mapping: str = "concentric") -> np.ndarray:
    """(n, 3) cosine-distributed unit directions (z ≥ 0) from (n, 2) points in [0, 1)².

    ``mapping="concentric"``: Shirley–Chiu's disk map, lifted to the
    hemisphere (Malley's method).  ``mapping="polar"``: r = √u₀, φ = 2πu₁,
    z = √(1 − u₀) — smooth away from the pole, so an Owen-scrambled net keeps
    its O(n^−3/2) rate (the concentric map's kinks on the square's diagonals
    cost it about a third of an order, measured in the tests).
    """
    if mapping == "polar":
        u = _as_square(u)
        r = np.sqrt(u[:, 0])
        phi = 2.0 * np.pi * u[:, 1]
        d = np.stack([r * np.cos(phi), r * np.sin(phi)], axis=1)
    elif mapping == "concentric":
        d = concentric_disk(u)
    else:
        raise ValueError(f"mapping must be 'concentric' or 'polar', got {mapping!r}")
    z = np.sqrt(np.maximum(0.0, 1.0 - np.einsum("ij,ij->i", d, d)))
    out = np.concatenate([d, z[:, None]], axis=1)
    return out / np.linalg.norm(out, axis=1, keepdims=True)


def square_to_uniform_sphere(u) -> np.ndarray:
    """(n, 3) uniform unit directions from (n, 2) points: z = 1 − 2u₀, φ = 2πu₁ (Archimedes)."""
    u = _as_square(u)
    z = 1.0 - 2.0 * u[:, 0]
    r = np.sqrt(np.maximum(0.0, 1.0 - z * z))
    phi = 2.0 * np.pi * u[:, 1]
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def uniform_sphere_pdf(dirs) -> np.ndarray:
    """(n,) the density 1/(4π) of :func:`uniform_sphere` at unit ``dirs``."""
    d = np.asarray(dirs, dtype=np.float64)
    return np.full(d.shape[:-1], 1.0 / (4.0 * np.pi))


def cosine_hemisphere_pdf(dirs) -> np.ndarray:
    """(n,) the density max(0, z)/π of the cosine-weighted samplers at unit ``dirs``."""
    d = np.asarray(dirs, dtype=np.float64)
    return np.maximum(0.0, d[..., 2]) / np.pi


# ----------------------------------------------------------------------------
# point sets on the square
# ----------------------------------------------------------------------------
def grid_shape(n: int) -> tuple[int, int]:
    """(nx, ny) with nx·ny = n and nx the largest divisor of n not above √n.

    >>> grid_shape(256), grid_shape(512), grid_shape(7)
    ((16, 16), (16, 32), (1, 7))
    """
    n = _count(n)
    if n == 0:
        return (0, 0)
    nx = math.isqrt(n)
    while n % nx:
        nx -= 1
    return nx, n // nx


def stratified_square(n: int, rng=None) -> np.ndarray:
    """(n, 2) jittered grid: one uniform point in each cell of an nx × ny grid (:func:`grid_shape`)."""
    n = _count(n)
    g = as_generator(rng)
    nx, ny = grid_shape(n)
    if n == 0:
        return np.zeros((0, 2))
    i, j = np.meshgrid(np.arange(nx), np.arange(ny), indexing="ij")
    jit = g.random((n, 2))
    return np.stack([(i.ravel() + jit[:, 0]) / nx, (j.ravel() + jit[:, 1]) / ny], axis=1)


def _reverse_bits32(x: np.ndarray) -> np.ndarray:
    x = x.astype(_U64) & _MASK32
    x = ((x >> _U64(1)) & _U64(0x55555555)) | ((x & _U64(0x55555555)) << _U64(1))
    x = ((x >> _U64(2)) & _U64(0x33333333)) | ((x & _U64(0x33333333)) << _U64(2))
    x = ((x >> _U64(4)) & _U64(0x0F0F0F0F)) | ((x & _U64(0x0F0F0F0F)) << _U64(4))
    x = ((x >> _U64(8)) & _U64(0x00FF00FF)) | ((x & _U64(0x00FF00FF)) << _U64(8))
    x = ((x >> _U64(16)) & _U64(0x0000FFFF)) | ((x & _U64(0x0000FFFF)) << _U64(16))
    return x & _MASK32


def _sobol_ints(n: int) -> tuple[np.ndarray, np.ndarray]:
    """First two Sobol dimensions of points 0 … n−1 as 32-bit integers (uint64 arrays).

    Dimension 0 is van der Corput's radical inverse (direction numbers
    v_k = 2^(31−k)); dimension 1 uses the primitive polynomial x + 1, whose
    direction numbers satisfy v_0 = 2³¹, v_k = v_{k−1} ⊕ (v_{k−1} >> 1)
    (Joe & Kuo's table, dimension 2).  Points come in Gray-code order (point i
    is the Sobol point of index i ⊕ (i >> 1)), as Antonov & Saleev's
    recurrence and ``scipy.stats.qmc.Sobol(2, scramble=False)`` produce them;
    Gray coding permutes every aligned block of 2^m indices within itself,
    so those blocks are still nets.
    """
    i = np.arange(n, dtype=_U64)
    idx = i ^ (i >> _U64(1))
    x = np.zeros(n, dtype=_U64)
    y = np.zeros(n, dtype=_U64)
    v = 1 << 31
    for k in range(32):
        bit = ((idx >> _U64(k)) & _U64(1)).astype(bool)
        if not bit.any() and (1 << k) > n:
            break
        x[bit] ^= _U64(1 << (31 - k))
        y[bit] ^= _U64(v)
        v ^= v >> 1
    return x, y


def _mix64(z: np.ndarray) -> np.ndarray:
    """SplitMix64's finaliser: a bijective 64-bit avalanche hash (uint64 arrays)."""
    z = z ^ (z >> _U64(30))
    z = z * _U64(0xBF58476D1CE4E5B9)
    z = z ^ (z >> _U64(27))
    z = z * _U64(0x94D049BB133111EB)
    return z ^ (z >> _U64(31))


def owen_scramble(x, seed: int) -> np.ndarray:
    """Nested uniform (Owen) scramble of 32-bit integer coordinates.

    Bit 31 − k (the k-th most significant) is flipped by a pseudo-random bit
    that depends on ``seed``, the level k and the k bits above it, so every
    node of the binary tree of intervals has its own flip.

    Parameters
    ----------
    x : (n,) integer array, values in [0, 2³²)
    seed : int in [0, 2⁶⁴)

    Returns
    -------
    (n,) uint64, values in [0, 2³²)
    """
    x = np.asarray(x).astype(_U64) & _MASK32
    seed_arr = np.array([int(seed) & 0xFFFFFFFFFFFFFFFF], dtype=_U64)
    base = _mix64(seed_arr)
    out = x.copy()
    for k in range(32):
        shift = _U64(32 - k)
        prefix = (x >> shift) if k else np.zeros_like(x)
        # (level, prefix) → one key; the level sits above any 32-bit prefix
        key = (prefix | (_U64(k + 1) << _U64(32))) ^ base
        flip = _mix64(key) >> _U64(63)
        out ^= flip << _U64(31 - k)
    return out & _MASK32


def sobol_2d(n: int, rng=None, *, scramble: bool = True) -> np.ndarray:
    """(n, 2) points of the 2-D Sobol sequence in [0, 1), Owen-scrambled unless ``scramble=False``.

    Each dimension gets its own scramble seed drawn from ``rng``.

    >>> sobol_2d(4, scramble=False).tolist()
    [[0.0, 0.0], [0.5, 0.5], [0.75, 0.25], [0.25, 0.75]]
    """
    n = _count(n)
    if n > 2**32:
        raise ValueError(f"n must be <= 2**32 for a 32-bit Sobol sequence, got {n}")
    x, y = _sobol_ints(n)
    if scramble:
        g = as_generator(rng)
        sx, sy = (int(s) for s in g.integers(0, 2**63, size=2))
        x, y = owen_scramble(x, sx), owen_scramble(y, sy)
    # centre each point in its 2⁻³² cell (so no coordinate is exactly 0)
    off = 0.5 if scramble else 0.0
    return np.stack([(x.astype(np.float64) + off) * _INV_2_32, (y.astype(np.float64) + off) * _INV_2_32], axis=1)


# ----------------------------------------------------------------------------
# the samplers
# ----------------------------------------------------------------------------
def uniform_sphere(n: int, rng=None):
    """``n`` independent uniform directions on the sphere.

    Returns
    -------
    dirs : (n, 3) float64, pdf : (n,) float64 (= 1/4π)
    """
    u = as_generator(rng).random((_count(n), 2))
    d = square_to_uniform_sphere(u)
    return d, uniform_sphere_pdf(d)


def cosine_hemisphere(n: int, rng=None):
    """``n`` independent cosine-weighted directions about +z.

    Returns
    -------
    dirs : (n, 3) float64 with z ≥ 0, pdf : (n,) float64 (= z/π)
    """
    u = as_generator(rng).random((_count(n), 2))
    d = square_to_cosine_hemisphere(u)
    return d, cosine_hemisphere_pdf(d)


def sample_directions(sampler: str, n: int, rng=None, *, batches: int = 1):
    """``batches`` × ``n`` directions of a named sampler (see the module table).

    Each consecutive block of ``n`` is a complete set of its own — an
    independent jittered grid for "stratified", the next 2^m-aligned block of
    the same scrambled Sobol sequence for "sobol" (a net when ``n`` is a power
    of two) — so batch means are independent-ish estimates whose spread
    measures the error (the adaptive baker uses that).

    Returns
    -------
    dirs : (batches·n, 3) float64 unit vectors (local frame, +z = normal)
    pdf : (batches·n,) float64

    >>> d, p = sample_directions("sobol", 8, rng=1)
    >>> d.shape, bool(np.allclose(p, d[:, 2] / np.pi))
    ((8, 3), True)
    """
    if sampler not in SAMPLERS:
        raise ValueError(f"sampler must be one of {', '.join(SAMPLERS)}, got {sampler!r}")
    n = _count(n)
    b = _count(batches, "batches")
    g = as_generator(rng)
    total = n * b
    if sampler == "uniform":
        return uniform_sphere(total, g)
    if sampler == "cosine":
        return cosine_hemisphere(total, g)
    if sampler == "stratified":
        u = np.concatenate([stratified_square(n, g) for _ in range(b)]) if total else np.zeros((0, 2))
    else:
        u = sobol_2d(total, g)
    d = square_to_cosine_hemisphere(u, SQUARE_MAP[sampler])
    return d, cosine_hemisphere_pdf(d)
