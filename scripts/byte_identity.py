#!/usr/bin/env python3
"""Byte identity of prtbake's outputs: record the SHA-256 of a fixed set of commands' outputs, or check them.

    python scripts/byte_identity.py record baseline.json [--repo CHECKOUT]
    python scripts/byte_identity.py check  baseline.json [--repo CHECKOUT]

A restructuring of the code must leave every output byte for byte as it
was.  This runs a fixed list of ``python cli.py ...`` commands in the
checkout ``--repo`` (default: the one holding this script; run an older
revision from a ``git worktree add``) into a temporary folder, and records
one SHA-256 per output file:

* every bundled scene's mesh (``scenes/*.toml``) baked in each mode
  (unshadowed, shadowed, interreflected; the knot and the room have coloured
  albedo), with the uniform sampler, without the control variate, with
  ``--samples auto``, ``--bands auto`` (with and without a light, at a fixed
  count and adaptive), on a Dask LocalCluster (``--scheduler local``, fixed
  and auto) and from a resumed checkpoint;
* ``relight`` (.npz, .ply, .glb) and ``render`` (.png, .exr) of bakes;
* the regression images (``regress --update --golden``: every scene's views,
  as the goldens would be written).

What is not a function of the inputs is left out of the hash: the bake's
``meta["timing"]`` (wall clock, workers, route, chunks run or resumed) and
the regression manifest (timings, git commit, platform); the temporary
folder's path, where an output records it (relight's meta names its
input), is written as ``{out}``.  Everything else
in an ``.npz`` (every array's dtype, shape and bytes, the rest of the meta)
and every other file's bytes are hashed.  Sample counts are kept small: the
whole run takes a few minutes on two cores.

``check`` exits 1 and lists the outputs whose hash differs (or that are
missing or new).  The list of commands is this script's own: record and
check with the same copy of it (``--repo`` picks the code that runs).
"""

from __future__ import annotations

import argparse
import hashlib
import io
import json
import os
import subprocess
import sys
import tempfile
import time
import zipfile
from pathlib import Path

#: (output name, cli arguments); ``{out}`` is the output folder, ``{X}`` the path of output X
MESHES = {"knot": "scenes/meshes/knot.ply", "rock": "scenes/meshes/rock.ply", "room": "scenes/meshes/box_room.ply",
          "sphere": "scenes/meshes/sphere_on_plane.ply"}
UPS = {"knot": "z"}  # as in the scene files


def commands() -> list[tuple[str, list[str]]]:
    """The fixed list: (name of the first output, cli arguments with {out} for the output folder)."""
    cmds = []
    w = ["--workers", "2", "--quiet"]
    for name, mesh in MESHES.items():
        up = ["--up", UPS[name]] if name in UPS else []
        b = ["bake", mesh, *up, *w]
        cmds += [
            (f"{name}-unshadowed.npz", b + ["--mode", "unshadowed", "--bands", "5", "-o", f"{{out}}/{name}-unshadowed.npz"]),
            (f"{name}-shadowed.npz", b + ["--samples", "64", "-o", f"{{out}}/{name}-shadowed.npz"]),
            (f"{name}-interreflected.npz", b + ["--mode", "interreflected", "--bounces", "2", "--samples", "32",
                                                "-o", f"{{out}}/{name}-interreflected.npz"]),
            (f"{name}-uniform.npz", b + ["--sampler", "uniform", "--samples", "48", "--seed", "3",
                                         "-o", f"{{out}}/{name}-uniform.npz"]),
            (f"{name}-stratified-nocv.npz", b + ["--sampler", "stratified", "--samples", "64", "--no-control-variate",
                                                 "-o", f"{{out}}/{name}-stratified-nocv.npz"]),
            (f"{name}-samples-auto.npz", b + ["--samples", "auto", "--tol", "0.1", "-o", f"{{out}}/{name}-samples-auto.npz"]),
            (f"{name}-bands-auto.npz", b + ["--bands", "auto", "--samples", "64", "-o", f"{{out}}/{name}-bands-auto.npz"]),
            (f"{name}-bands-auto-light.npz", b + ["--bands", "auto", "--samples", "64", "--probe", "sun-sky",
                                                  "-o", f"{{out}}/{name}-bands-auto-light.npz"]),
        ]
    room = ["bake", MESHES["room"], *w]
    rock = ["bake", MESHES["rock"], *w]
    cmds += [
        # the other --bands auto branches: two halves (interreflected), exact energy (unshadowed), adaptive count
        ("room-bands-auto-ir.npz", room + ["--mode", "interreflected", "--bounces", "1", "--bands", "auto", "--samples",
                                           "32", "-o", "{out}/room-bands-auto-ir.npz"]),
        ("room-bands-auto-ir-light.npz", room + ["--mode", "interreflected", "--bounces", "1", "--bands", "auto",
                                                 "--samples", "32", "--probe", "scenes/probes/sky.exr",
                                                 "-o", "{out}/room-bands-auto-ir-light.npz"]),
        ("rock-bands-auto-unshadowed.npz", rock + ["--mode", "unshadowed", "--bands", "auto",
                                                   "-o", "{out}/rock-bands-auto-unshadowed.npz"]),
        ("rock-both-auto.npz", rock + ["--samples", "auto", "--bands", "auto", "--tol", "0.1",
                                       "-o", "{out}/rock-both-auto.npz"]),
        ("room-both-auto-ir.npz", room + ["--mode", "interreflected", "--bounces", "1", "--samples", "auto",
                                          "--bands", "auto", "--tol", "0.15", "-o", "{out}/room-both-auto-ir.npz"]),
        ("rock-robust.npz", rock + ["--robust", "--samples", "32", "--bands", "3", "-o", "{out}/rock-robust.npz"]),
        ("rock.glb", rock + ["--samples", "32", "-o", "{out}/rock.glb"]),
        # Dask: fixed count with bounces (coloured), and adaptive
        ("room-dask.npz", ["bake", MESHES["room"], "--quiet", "--mode", "interreflected", "--bounces", "1",
                           "--samples", "32", "--scheduler", "local", "--dask-workers", "2",
                           "-o", "{out}/room-dask.npz"]),
        ("rock-dask-auto.npz", ["bake", MESHES["rock"], "--quiet", "--samples", "auto", "--tol", "0.1",
                                "--scheduler", "local", "--dask-workers", "2", "-o", "{out}/rock-dask-auto.npz"]),
        # threads with a checkpoint, then the same bake resumed from a kept checkpoint (see run())
        ("sphere-checkpoint.npz", ["bake", MESHES["sphere"], *w, "--samples", "64", "--checkpoint",
                                   "-o", "{out}/sphere-checkpoint.npz"]),
        # relight and render
        ("rock-relit.npz", ["relight", "{out}/rock-shadowed.npz", "--probe", "scenes/probes/studio.exr", "--rotate",
                            "90,0,0", "-o", "{out}/rock-relit.npz", "--ply", "{out}/rock-relit.ply",
                            "--glb", "{out}/rock-relit.glb"]),
        ("knot-relit.npz", ["relight", "{out}/knot-interreflected.npz", "--probe", "sun-sky", "--window", "lanczos",
                            "-o", "{out}/knot-relit.npz"]),
        ("sphere-view.png", ["render", "{out}/sphere-shadowed.npz", "--probe", "scenes/probes/sky.exr", "--rotate",
                             "150,0,0", "--size", "160x120", "--exposure", "-1.5", "-o", "{out}/sphere-view.png"]),
        ("room-view.exr", ["render", "{out}/room-interreflected.npz", "--probe", "scenes/probes/sky.exr",
                           "--size", "160x120", "-o", "{out}/room-view.exr"]),
        ("knot-view.png", ["render", "{out}/knot-shadowed.npz", "--probe", "sun-sky", "--size", "120x90",
                           "--background", "black", "-o", "{out}/knot-view.png"]),
        # the regression images of every scene, written as goldens into a folder of their own
        ("golden", ["regress", "--update", "--golden", "{out}/golden", "--workers", "2"]),
    ]
    return cmds


def _npz_digest(data: bytes, out: Path) -> str:
    """SHA-256 over every array of an .npz (name, dtype, shape, bytes), a ``meta`` JSON without ``timing``
    and with the output folder ``out`` written as ``{out}`` (relight records its input's path)."""
    import numpy as np

    h = hashlib.sha256()
    with np.load(io.BytesIO(data), allow_pickle=False) as z:
        for name in sorted(z.files):
            a = z[name]
            if name == "meta":
                meta = json.loads(a.item().replace(str(out), "{out}"))
                if isinstance(meta, dict):
                    meta.pop("timing", None)
                a = np.array(json.dumps(meta, sort_keys=True))
            h.update(f"{name}|{a.dtype.str}|{a.shape}|".encode())
            h.update(np.ascontiguousarray(a).tobytes())
    return h.hexdigest()


def _glb_digest(data: bytes) -> str:
    """SHA-256 of a GLB with a bake's ``timing`` taken out of its JSON chunk (``extras.prtbake``)."""
    import struct

    length = struct.unpack_from("<I", data, 12)[0]
    doc = json.loads(data[20:20 + length])
    extras = doc.get("scenes", [{}])[0].get("extras", {}) if doc.get("scenes") else {}
    meta = extras.get("prtbake")
    if isinstance(meta, dict):
        meta.pop("timing", None)
    elif isinstance(meta, str):
        m = json.loads(meta)
        m.pop("timing", None)
        extras["prtbake"] = json.dumps(m, sort_keys=True)
    h = hashlib.sha256(json.dumps(doc, sort_keys=True).encode())
    h.update(data[20 + length:])
    return h.hexdigest()


def digest(path: Path, out: Path) -> str:
    """The SHA-256 recorded for the output ``path`` of a run into the folder ``out``."""
    data = path.read_bytes()
    if path.suffix == ".npz" and zipfile.is_zipfile(io.BytesIO(data)):
        return _npz_digest(data, out)
    if path.suffix == ".glb":
        return _glb_digest(data)
    return hashlib.sha256(data).hexdigest()


def run(repo: Path, out: Path, log) -> dict:
    """Run every command in ``repo`` into ``out``; return {output path relative to out: sha256}."""
    env = dict(os.environ, PYTHONPATH=str(repo), PYTHONHASHSEED="0")
    for name, args in commands():
        args = [a.replace("{out}", str(out)) for a in args]
        t0 = time.perf_counter()
        r = subprocess.run([sys.executable, "cli.py", *args], cwd=repo, env=env, capture_output=True, text=True)
        if r.returncode != 0:
            raise SystemExit(f"byte_identity: {' '.join(args)} failed ({r.returncode}):\n{r.stderr[-2000:]}")
        log(f"{time.perf_counter() - t0:6.1f} s  {name}")
        if name == "sphere-checkpoint.npz":
            # the checkpoint folder was removed after saving: resume a bake from chunks kept by a first run
            ck = out / "sphere-resumed.npz.chunks"
            first = subprocess.run([sys.executable, "-c", _RESUME_FIRST, str(repo), str(ck)], cwd=repo, env=env,
                                   capture_output=True, text=True)
            if first.returncode != 0:
                raise SystemExit(f"byte_identity: the checkpointed first run failed:\n{first.stderr[-2000:]}")
            r = subprocess.run([sys.executable, "cli.py", *args[:-1], str(out / "sphere-resumed.npz"), "--resume"],
                               cwd=repo, env=env, capture_output=True, text=True)
            if r.returncode != 0:
                raise SystemExit(f"byte_identity: the resumed bake failed ({r.returncode}):\n{r.stderr[-2000:]}")
            log("          sphere-resumed.npz")
    hashes = {}
    for p in sorted(out.rglob("*")):
        if p.is_file() and p.name != "manifest.json":
            hashes[str(p.relative_to(out))] = digest(p, out)
    return hashes


#: a bake of the sphere that checkpoints its chunks and is stopped after three of them
_RESUME_FIRST = """
import sys
sys.path.insert(0, sys.argv[1])
from prtbake.bake import bake
class Stop(Exception):
    pass
def progress(done, total):
    if done == 3:
        raise Stop
try:
    bake("scenes/meshes/sphere_on_plane.ply", samples=64, workers=1, checkpoint=sys.argv[2], progress=progress)
except Stop:
    pass
else:
    raise SystemExit("the bake was not stopped")
"""


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("action", choices=("record", "check"))
    ap.add_argument("json", type=Path, help="the recorded hashes (written by record, read by check)")
    ap.add_argument("--repo", type=Path, default=Path(__file__).resolve().parents[1],
                    help="the checkout whose cli.py runs (default: this script's)")
    ap.add_argument("--keep", type=Path, default=None, help="write the outputs here instead of a temporary folder")
    a = ap.parse_args(argv)
    repo = a.repo.resolve()
    log = lambda s: print(s, file=sys.stderr, flush=True)  # noqa: E731
    t0 = time.perf_counter()
    if a.keep is not None:
        a.keep.mkdir(parents=True, exist_ok=False)
        hashes = run(repo, a.keep.resolve(), log)
    else:
        with tempfile.TemporaryDirectory(prefix="prtbake-bytes-") as tmp:
            hashes = run(repo, Path(tmp), log)
    log(f"{len(hashes)} outputs in {time.perf_counter() - t0:.0f} s")
    if a.action == "record":
        rev = subprocess.run(["git", "-C", str(repo), "rev-parse", "HEAD"], capture_output=True, text=True).stdout.strip()
        a.json.write_text(json.dumps({"commit": rev or None, "sha256": hashes}, indent=1, sort_keys=True) + "\n")
        log(f"wrote {a.json}")
        return 0
    want = json.loads(a.json.read_text())["sha256"]
    bad = [f"differs: {k}" for k in sorted(want) if k in hashes and hashes[k] != want[k]]
    bad += [f"missing: {k}" for k in sorted(want) if k not in hashes]
    bad += [f"new:     {k}" for k in sorted(hashes) if k not in want]
    for line in bad:
        print(line)
    print(f"{len(want) - sum(1 for b in bad if not b.startswith('new'))} of {len(want)} outputs identical"
          + ("" if not bad else f"; {len(bad)} problems"))
    return 1 if bad else 0


if __name__ == "__main__":
    sys.exit(main())
