"""Compressed transfer: relit error against stored bytes for clustered PCA and its simpler rivals.

For each transfer (the Stanford bunny, grey and with a coloured albedo baked
interreflected; the armadillo (43k vertices) with the same coloured albedo,
interreflected; the Cesium milk truck (3564 vertices) with its own
materials' albedo, interreflected; the demo scene ``scenes/sphere.toml``'s
mesh; all at 4 bands) and each real probe (Grace Cathedral and Kerner from
``../shared/data/probes``; without that folder the demo's sky probe and the
analytic studio light), the methods are

* **cpca** — :func:`prtbake.compress.compress` at K × P on a grid, with the
  metric ``prtbake compress`` uses without ``--probe`` (the analytic
  lights', not the test probes'), a coloured transfer divided by its albedo
  as ``prtbake compress`` does (the float16 factor counted in the bytes),
  with the weights stored three ways: float32 (**cpca**), 16-bit codes
  (**cpca16**) and 8-bit codes (**cpca8**) with a step per cluster and basis
  vector (:func:`prtbake.compress.quantise_weights`; the same clustering);
* **pca**, **pca16**, **pca8** — the same with K = 1 (plain PCA);
* **float16** — every value rounded to half precision;
* **uint8** — 8-bit codes per value with a per-cluster, per-coefficient
  offset and scale (64 k-means clusters; ids, codes and the float32 ranges
  are counted);
* **bands** — the transfer truncated to its first 1, 2 or 3 bands;

and each is relit under the probe unturned and under 7 seeded random
rotations (not the 3 that ``--tol`` measures under besides the unturned
probe; the --tol check quotes the 7 alone).  The
error is the relative RMSE over vertices against the uncompressed relight,
worst over the rotations; bytes are the stored arrays' over the float32
transfer's.  ``--tol`` is then checked against the measured curve: the size
it picks (with the probe as ``--probe``) against the smallest measured CPCA
size meeting the tolerance under the study's rotations.

Writes ``compress.csv`` (one row per transfer, probe, method and size),
``compress-tol.csv``, ``compress.png`` (error against bytes, one panel per
transfer) and ``compress.md``.  The mesh and probe paths, bakes and plotting
are local helpers of this module.
"""

from __future__ import annotations

import csv
import math
import os
import time
from pathlib import Path

import numpy as np

NAME = "compress"
HELP = "relit error against stored bytes: CPCA at K x P, plain PCA, float16, 8-bit, band truncation; --tol's pick"

#: rotations of each probe the methods are relit under (the first is the identity)
ROTATIONS = 8
#: the seed of those rotations (the compressor's --tol uses seed 0)
ROTATION_SEED = 12345
#: the transfer targets of docs/compression.md
TARGET_ERROR, TARGET_BYTES = 0.01, 1 / 6


def add_arguments(p):
    p.add_argument("--samples", type=int, default=256, help="bake samples per vertex (default 256)")


def _data_dir() -> Path:
    """``$PRTBAKE_DATA`` or ``../shared/data`` beside the repository (may not exist)."""
    env = os.environ.get("PRTBAKE_DATA")
    return Path(env) if env else Path(__file__).resolve().parents[2].parent / "shared" / "data"


def _repo() -> Path:
    return Path(__file__).resolve().parents[2]


def _transfers(quick: bool, samples: int):
    """[(label, transfer (v, c) or (v, 3, c) float32, up, albedo (v, 3))]: the bakes the study compresses."""
    from ..bake import bake
    from ..mesh import Mesh, load_mesh
    from ..scenes import load_scene

    def coloured(m):
        # a smooth coloured albedo field, baked with two bounces, so that the channels differ per vertex
        p = (m.vertices - m.vertices.min(axis=0)) / np.ptp(m.vertices, axis=0).max()
        albedo = 0.5 + 0.3 * np.sin(2 * np.pi * np.stack([2 * p[:, 0] + p[:, 1], 3 * p[:, 1],
                                                          2 * p[:, 2] + p[:, 0]], axis=1))
        mc = Mesh.from_arrays(m.vertices, m.faces, m.normals, albedo, up=m.up)
        return bake(mc, 4, mode="interreflected", samples=samples)

    out = []
    scene = load_scene(_repo() / "scenes" / "sphere.toml")
    mesh = load_mesh(scene.mesh, up=scene.up)
    if scene.albedo is not None:
        mesh = Mesh.from_arrays(mesh.vertices, mesh.faces, mesh.normals, np.asarray(scene.albedo), up=scene.up)
    r = bake(mesh, 4, samples=16 if quick else samples)
    out.append(("demo sphere_on_plane", r.transfer, mesh.up, r.albedo))
    bunny = _data_dir() / "meshes" / "stanford-bunny.obj"
    if not quick and bunny.is_file():
        m = load_mesh(bunny)
        r = bake(m, 4, samples=samples)
        out.append(("bunny grey", r.transfer, m.up, r.albedo))
        r = coloured(m)
        out.append(("bunny RGB interreflected", r.transfer, m.up, r.albedo))
    armadillo = _data_dir() / "meshes" / "armadillo.obj"
    if not quick and armadillo.is_file():
        m = load_mesh(armadillo)
        r = coloured(m)
        out.append(("armadillo RGB interreflected", r.transfer, m.up, r.albedo))
    truck = _data_dir() / "meshes" / "gltf" / "CesiumMilkTruck.glb"
    if not quick and truck.is_file():
        m = load_mesh(truck)  # its own materials' albedo, coloured
        r = bake(m, 4, mode="interreflected", samples=samples)
        out.append(("truck RGB interreflected", r.transfer, m.up, r.albedo))
    return out


def _probes(quick: bool, up: str):
    """[(label, (c, 3) coefficients)] of the real probes (or the fallbacks) at 4 bands."""
    from ..scenes import resolve_probe

    folder = _data_dir() / "probes"
    names = ("grace_latlong.exr", "KernerEnvLatLong.exr")
    if not quick and all((folder / n).is_file() for n in names):
        specs = [str(folder / n) for n in names]
    else:
        specs = [str(_repo() / "scenes" / "probes" / "sky.exr"), "studio"]
    return [(Path(s).name, resolve_probe(s, n_bands=4, up=up).coeffs) for s in specs]


def _turns(L):
    from ..compress import turned

    return turned(L, ROTATIONS, ROTATION_SEED)


def _uint8(T: np.ndarray, clusters: int):
    """(decoded transfer, stored bytes) of 8-bit codes with a per-cluster, per-value offset and scale."""
    from ..compress import compress

    v = T.shape[0]
    X = T.reshape(v, -1).astype(np.float64)
    ids = compress(T, clusters, 0, refine=0).cluster.astype(np.intp)
    K = int(ids.max()) + 1
    lo = np.full((K, X.shape[1]), np.inf)
    hi = np.full((K, X.shape[1]), -np.inf)
    np.minimum.at(lo, ids, X)
    np.maximum.at(hi, ids, X)
    lo, hi = lo.astype(np.float32).astype(np.float64), hi.astype(np.float32).astype(np.float64)
    step = np.where(hi > lo, (hi - lo) / 255.0, 1.0)
    codes = np.clip(np.rint((X - lo[ids]) / step[ids]), 0, 255)
    decoded = (lo[ids] + codes * step[ids]).astype(np.float32).reshape(T.shape)
    return decoded, int(v * X.shape[1] + v + 2 * 4 * K * X.shape[1])


def _time_ms(fn, repeats=5) -> float:
    fn()
    ts = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        ts.append(time.perf_counter() - t)
    return float(np.median(ts)) * 1e3


def _sizes(quick: bool, v: int, m: int):
    """[(K, P)] of the CPCA grid: K = 1 is plain PCA."""
    if quick:
        return [(1, 1), (1, 2), (8, 1), (8, 2)]
    pca = [(1, P) for P in (1, 2, 3, 4, 6, 8, 12) if P < m]
    if m > 16:  # coloured: the slowest to cluster, so a coarser grid reaching further in P
        return pca + [(K, P) for K in (16, 64, 256) for P in (2, 4, 6, 8, 10, 12) if K < v]
    # the K from 16 up and the P up to 8 that --tol tries, so that its pick can be held to the curve
    return pca + [(K, P) for K in (16, 32, 64, 128, 256) for P in range(1, 9) if K < v]


def _measure(label, T, up, albedo, probes, quick, rows):
    from ..compress import band_metric, compress, default_lights, quantise_weights, relit_error
    from ..relight import relight

    v = T.shape[0]
    m = int(np.prod(T.shape[1:]))
    full = 4 * v * m
    lights = {name: _turns(L) for name, L in probes}
    refs = {name: [relight(T, L) for L in Ls] for name, Ls in lights.items()}
    t_full = _time_ms(lambda: relight(T, lights[probes[0][0]][1]))

    def record(method, size, nbytes, relit, t_ms):
        for name in lights:
            err = max(relit_error(r, relit(L)) for r, L in zip(refs[name], lights[name]))
            rows.append(dict(transfer=label, vertices=v, values=m, probe=name, method=method, size=size,
                             bytes=nbytes, bytes_ratio=nbytes / full, relit_error=err, relight_ms=t_ms,
                             full_relight_ms=t_full))

    metric = band_metric(default_lights(4, up), 1 if T.ndim == 2 else 3)
    albedo = albedo if T.ndim == 3 else None  # as prtbake compress: a coloured transfer is divided by it
    for K, P in _sizes(quick, v, m):
        t0 = time.perf_counter()
        ct32 = compress(T, K, P, metric=metric, albedo=albedo)
        dt = time.perf_counter() - t0
        t_ms = _time_ms(lambda: ct32.relight(lights[probes[0][0]][1]))
        for bits in (32, 16, 8):
            ct = quantise_weights(ct32, bits)
            method = ("pca" if K == 1 else "cpca") + ("" if bits == 32 else str(bits))
            # relighting reads the decoded float32 weights: the same time at every width
            record(method, f"K={ct.n_clusters} P={P}", ct.nbytes, lambda L, ct=ct: ct.relight(L), t_ms)
            errs = []
            for r in rows[-len(lights):]:
                r["compress_s"] = dt
                r["weight_bits"] = bits
                errs.append(f"{r['relit_error']:.4f}")
            print(f"  {label}: {method} {rows[-1]['size']}: {ct.nbytes / full:.3f} of the bytes, "
                  f"errors {', '.join(errs)} ({dt:.1f} s)", flush=True)
    T16 = T.astype(np.float16).astype(np.float32)
    record("float16", "half", 2 * v * m, lambda L: relight(T16, L), math.nan)
    T8, nb8 = _uint8(T, 8 if quick else 64)
    record("uint8", "64 clusters" if not quick else "8 clusters", nb8, lambda L: relight(T8, L), math.nan)
    for nb in (1, 2, 3):
        c = nb * nb
        Tb = np.ascontiguousarray(T[..., :c])
        record("bands", f"{nb} bands", 4 * v * c * (1 if T.ndim == 2 else 3),
               lambda L, Tb=Tb, c=c: relight(Tb, L[:c]), math.nan)


def _tol_check(label, T, up, albedo, probes, quick, rows, tol_rows):
    """--tol's pick (the probe as --probe) against the smallest measured CPCA size meeting it."""
    from ..compress import TURNS, band_metric, compress_to_tolerance, relit_error, turned
    from ..relight import relight

    name, L = probes[0]
    ch = 1 if T.ndim == 2 else 3
    full = 4 * T.size
    study_lights = _turns(L)[1:]  # the unturned probe is in --tol's own set too: only the other rotations
    refs = [relight(T, Li) for Li in study_lights]
    for tol in ((0.05,) if quick else (0.01, 0.02, 0.05)):
        t0 = time.perf_counter()
        tl = turned(L, TURNS, 0)
        choice = compress_to_tolerance(T, tol, tl, metric=band_metric(tl, ch), albedo=albedo if ch == 3 else None,
                                       clusters=[1, 4, 8] if quick else None, weight_bits=(8, 16))
        dt = time.perf_counter() - t0
        err = max(relit_error(r, choice.compressed.relight(Li)) for r, Li in zip(refs, study_lights))
        # the measured curve: every CPCA/PCA size of the study grid, under the study's rotations
        curve = [r for r in rows if r["transfer"] == label and r["probe"] == name and _is_cpca(r["method"])]
        meeting = [r for r in curve if r["relit_error"] <= tol]
        best = min(meeting, key=lambda r: r["bytes"]) if meeting else None
        tol_rows.append(dict(transfer=label, probe=name, tol=tol, picked=f"K={choice.compressed.n_clusters} "
                             f"P={choice.pca} {choice.compressed.weight_bits}-bit", picked_bytes_ratio=choice.bytes / full, met=choice.met,
                             error_own_lights=choice.error, error_study_lights=err,
                             curve_best=f"{best['size']} {best['weight_bits']}-bit" if best else "none",
                             curve_best_bytes_ratio=best["bytes_ratio"] if best else math.nan,
                             picked_over_curve=(choice.bytes / best["bytes"]) if best else math.nan,
                             seconds=dt))
        print(f"  {label}: --tol {tol}: {tol_rows[-1]['picked']} at {choice.bytes / full:.3f} of the bytes "
              f"(error {choice.error:.4f}, {err:.4f} under {ROTATIONS - 1} other rotations); curve's best "
              f"{tol_rows[-1]['curve_best']} ({dt:.0f} s)", flush=True)


def _is_cpca(method: str) -> bool:
    """A CPCA or plain-PCA row at any weight width."""
    return method.rstrip("0123456789") in ("cpca", "pca")


def _chart(path, rows, labels):
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import matplotlib.ticker

    from ..io import atomic_output

    fig, axes = plt.subplots(1, len(labels), figsize=(5.2 * len(labels), 4.4), squeeze=False)
    styles = {"cpca": ("o", "C0"), "cpca16": ("o", "C5"), "cpca8": ("o", "C6"), "pca": ("s", "C1"),
              "pca8": ("s", "C7"), "float16": ("^", "C2"), "uint8": ("v", "C3"), "bands": ("D", "C4")}
    for ax, label in zip(axes[0], labels):
        mine = [r for r in rows if r["transfer"] == label]
        for method, (mk, col) in styles.items():
            pts = sorted(((r["bytes_ratio"], max(q["relit_error"] for q in mine if q["method"] == method
                                                 and q["size"] == r["size"]))
                          for r in mine if r["method"] == method), key=lambda t: t[0])
            pts = sorted(set(pts))
            if method.startswith("cpca"):  # the lower envelope over K: the best error at each size
                env, best = [], math.inf
                for x, y in pts:
                    if y < best:
                        env.append((x, y))
                        best = y
                ax.plot(*zip(*pts), mk, color=col, ms=3, alpha=0.35)
                pts = env
            if pts:
                ax.plot(*zip(*pts), mk + "-", color=col, ms=4, label=method)
        ax.axhline(TARGET_ERROR, color="grey", ls=":", lw=1)
        ax.axvline(TARGET_BYTES, color="grey", ls=":", lw=1)
        ax.set_xscale("log")
        ax.set_yscale("log")
        ticks = [t for t in (0.02, 0.05, 0.1, 0.2, 0.5, 1.0, 2.0)
                 if min(r["bytes_ratio"] for r in mine) / 1.5 <= t <= max(r["bytes_ratio"] for r in mine) * 1.5]
        ax.set_xticks(ticks, [f"{t:g}" for t in ticks])
        ax.xaxis.set_minor_formatter(matplotlib.ticker.NullFormatter())
        ax.set_xlabel("stored bytes / float32 transfer bytes")
        ax.set_ylabel("relit error (relative RMSE, worst probe x rotation)")
        ax.set_title(f"{label} ({mine[0]['vertices']} vertices, {mine[0]['values']} values)", fontsize=9)
        ax.grid(True, which="both", alpha=0.3)
        ax.legend(fontsize=8)
    fig.suptitle("Compressed transfer, 4 bands: relit error against stored bytes\n(dotted: 1 % at 1/6 of the bytes; "
                 "faint dots: every CPCA K x P, line: their lower envelope)", fontsize=9)
    fig.tight_layout()
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=90)
    plt.close(fig)


def _write_csv(path, rows):
    from ..io import atomic_output

    keys = list(dict.fromkeys(k for r in rows for k in r))
    with atomic_output(path) as tmp, open(tmp, "w", newline="") as f:
        wr = csv.DictWriter(f, fieldnames=keys)
        wr.writeheader()
        wr.writerows(rows)


def _worst_by_size(rows, label):
    """{(method, size): the row of the worst probe} of one transfer."""
    sizes = {}
    for r in rows:
        if r["transfer"] != label:
            continue
        key = (r["method"], r["size"])
        if key not in sizes or r["relit_error"] > sizes[key]["relit_error"]:
            sizes[key] = r
    return sizes


def _summary(rows, tol_rows, labels) -> list:
    lines = ["# Compressed transfer: relit error against bytes", "",
             f"Target: relit error ≤ {TARGET_ERROR:.0%} at ≤ 1/6 of the bytes. Error: relative RMSE over vertices "
             f"against the uncompressed relight, worst over the probe unturned and {ROTATIONS - 1} seeded "
             "rotations, and over the probes. Bytes: stored / float32 transfer.", "",
             "| transfer | smallest CPCA/PCA size with error ≤ 1 % (bytes) | best error at ≤ 1/6 of the bytes | "
             "float16 error | uint8 error (bytes) | relight ms: full / CPCA at that size |",
             "|---|---|---|---:|---|---|"]
    for label in labels:
        sizes = _worst_by_size(rows, label)
        cp = [r for (meth, _), r in sizes.items() if _is_cpca(meth)]
        ok = [r for r in cp if r["relit_error"] <= TARGET_ERROR]
        best = min(ok, key=lambda r: r["bytes"]) if ok else None
        small = [r for r in cp if r["bytes_ratio"] <= TARGET_BYTES]
        bs = min(small, key=lambda r: r["relit_error"]) if small else None
        f16 = sizes[("float16", "half")]
        u8 = next(r for (meth, _), r in sizes.items() if meth == "uint8")
        ok_txt = f"{best['method']} {best['size']} ({best['bytes_ratio']:.3f})" if best else "none on the grid"
        bs_txt = f"{bs['relit_error']:.4f} ({bs['method']} {bs['size']}, {bs['bytes_ratio']:.3f})" if bs else "—"
        t_txt = f"{best['full_relight_ms']:.2f} / {best['relight_ms']:.2f}" if best else "—"
        lines.append(f"| {label} ({cp[0]['vertices']} v) | {ok_txt} | {bs_txt} | {f16['relit_error']:.2e} | "
                     f"{u8['relit_error']:.4f} ({u8['bytes_ratio']:.3f}) | {t_txt} |")
    lines += ["", "## --tol against the measured curve", "",
              "| transfer | probe | tol | picked (bytes) | error: own lights / 7 other rotations | curve's smallest (bytes) | "
              "picked / curve | seconds |", "|---|---|---:|---|---|---|---:|---:|"]
    for t in tol_rows:
        lines.append(f"| {t['transfer']} | {t['probe']} | {t['tol']} | {t['picked']} ({t['picked_bytes_ratio']:.3f}) "
                     f"| {t['error_own_lights']:.4f} / {t['error_study_lights']:.4f} | {t['curve_best']} "
                     f"({t['curve_best_bytes_ratio']:.3f}) | {t['picked_over_curve']:.2f} | {t['seconds']:.0f} |")
    return lines


def run(args) -> int:
    from ..io import atomic_output

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.samples < 1:
        raise ValueError(f"--samples must be >= 1, got {args.samples}")
    rows, tol_rows, labels = [], [], []
    for label, T, up, albedo in _transfers(args.quick, args.samples):
        probes = _probes(args.quick, up)
        print(f"{label}: {T.shape}, probes {', '.join(n for n, _ in probes)}", flush=True)
        labels.append(label)
        _measure(label, T, up, albedo, probes, args.quick, rows)
        _tol_check(label, T, up, albedo, probes, args.quick, rows, tol_rows)
    _write_csv(out / "compress.csv", rows)
    _write_csv(out / "compress-tol.csv", tol_rows)
    _chart(out / "compress.png", rows, labels)
    with atomic_output(out / "compress.md") as tmp:
        Path(tmp).write_text("\n".join(_summary(rows, tol_rows, labels)) + "\n")
    print("\n".join(_summary(rows, tol_rows, labels)))
    print(f"wrote compress.csv, compress-tol.csv, compress.png and compress.md in {out}")
    return 0
