"""Checkpoints: a bake's finished chunks in a folder beside its output, so an interrupted bake can resume.

Each finished chunk is written atomically to a folder keyed by the mesh and
every setting (:func:`checkpoint_fields`; not the worker count or the
route), so an interrupted bake continues where it stopped, on either
runner.  A chunk file holds its named result's fields by position, as
plain arrays (read back without pickle).
"""

from __future__ import annotations

import contextlib
import dataclasses
import hashlib
import json
import re
import zipfile
from pathlib import Path

import numpy as np

from .. import __version__
from ..errors import PrtbakeError
from ..io import atomic_output, write_bytes_atomic
from ..mesh import Mesh
from ..transfer import mesh_hash
from .settings import CHUNK_VERTICES, Settings
from .trace import ChunkState, Stats
from .vismap import coarse_step

__all__ = ["CHECKPOINT_SUFFIX", "checkpoint_folder", "checkpoint_fields", "Checkpoint", "remove_checkpoint"]

#: the checkpoint folder of an output file OUT is OUT + CHECKPOINT_SUFFIX
CHECKPOINT_SUFFIX = ".chunks"
_KEY_FILE = "key.json"
_CHECKPOINT_KIND = "prtbake bake checkpoint"


def checkpoint_folder(out) -> Path:
    """The checkpoint folder beside the output file ``out``: ``out`` + :data:`CHECKPOINT_SUFFIX`.

    >>> checkpoint_folder("bunny.npz").name
    'bunny.npz.chunks'
    """
    out = Path(out)
    return out.with_name(out.name + CHECKPOINT_SUFFIX)


def checkpoint_fields(mesh: Mesh, st: Settings, robust: bool) -> dict:
    """Everything a chunk's result depends on (not the worker count or the route)."""
    h = hashlib.sha256()
    for a in (mesh.normals.astype("<f8"), mesh.albedo.astype("<f8"), mesh.orphan.astype("u1")):
        h.update(np.ascontiguousarray(a).tobytes())
    used_tol = st.samples_auto or st.bands_auto
    return {"prtbake_version": __version__, "mesh_hash": mesh_hash(mesh.vertices, mesh.faces),
            "mesh_normals_albedo": h.hexdigest(), "n_bands": st.n_bands, "bands_auto": st.bands_auto,
            "mode": st.mode, "bounces": st.bounces, "samples": "auto" if st.samples_auto else st.samples,
            "sampler": st.sampler, "seed": st.seed, "tol": st.tol if used_tol else None, "up": st.up,
            "robust": bool(robust), "chunk_vertices": CHUNK_VERTICES, "control_variate": st.control_variate,
            # only when maps are baked, so a bake without them keeps its key
            **({"visibility": st.visibility, "visibility_step": coarse_step(st.visibility)} if st.visibility else {})}


def _fields_key(fields_: dict) -> str:
    return hashlib.sha256(json.dumps(fields_, sort_keys=True).encode()).hexdigest()


def _encode_result(result: tuple) -> dict:
    """A chunk's result (a named tuple) as arrays named by field position (an .npz, read back without pickle)."""
    out = {}
    for i, x in enumerate(result):
        if x is None:
            out[f"{i}.none"] = np.zeros(0)
        elif isinstance(x, np.ndarray):
            out[f"{i}.a"] = x
        elif isinstance(x, (int, np.integer)):
            out[f"{i}.int"] = np.array(int(x), dtype=np.int64)
        elif isinstance(x, Stats):
            out[f"{i}.stats"] = np.array([x.rays, x.ray_seconds, x.busy_seconds], dtype=np.float64)
        elif isinstance(x, ChunkState):
            for f in dataclasses.fields(x):
                if getattr(x, f.name) is not None:
                    out[f"{i}.state.{f.name}"] = getattr(x, f.name)
        else:  # pragma: no cover - every result element is one of the above
            raise TypeError(f"cannot checkpoint a {type(x).__name__}")
    return out


def _decode_result(z) -> tuple:
    items: dict = {}
    for name in z.files:
        i, tag = name.split(".", 1)
        i = int(i)
        if tag == "none":
            items[i] = None
        elif tag == "a":
            items[i] = z[name]
        elif tag == "int":
            items[i] = int(z[name])
        elif tag == "stats":
            s = z[name]
            items[i] = Stats(rays=int(s[0]), ray_seconds=float(s[1]), busy_seconds=float(s[2]))
        elif tag.startswith("state."):
            items.setdefault(i, {})[tag[len("state."):]] = z[name]
        else:
            raise ValueError(f"unknown entry {name!r}")
    return tuple(ChunkState(**items[i]) if isinstance(items[i], dict) else items[i] for i in range(len(items)))


class Checkpoint:
    """A folder of finished chunks: ``key.json`` (what bake they belong to) and ``<pass>-<k>.npz``.

    Every file is written atomically (:func:`prtbake.io.atomic_output`), so
    an interrupted bake leaves only whole chunks; the folder is made with the
    first finished chunk (a bake that fails before any leaves nothing).  Opening an existing folder
    needs ``resume`` and a key equal to this bake's; otherwise a one-line
    :class:`PrtbakeError` names what differs.
    """

    def __init__(self, folder, fields_: dict, resume: bool):
        self.folder = Path(folder)
        self.fields = fields_
        key = _fields_key(fields_)
        f = self.folder
        if f.exists() and not f.is_dir():
            raise PrtbakeError(f"checkpoint {f} exists and is not a folder")
        if f.is_dir() and not resume:
            raise PrtbakeError(f"checkpoint folder {f} exists (from an interrupted bake?): continue it with "
                               f"--resume, or remove it")
        if f.is_dir():
            try:
                old = json.loads((f / _KEY_FILE).read_text())
            except (OSError, ValueError) as e:
                raise PrtbakeError(f"checkpoint folder {f} has no readable {_KEY_FILE} ({type(e).__name__}): "
                                   f"not a prtbake checkpoint; remove it") from None
            if not isinstance(old, dict) or old.get("kind") != _CHECKPOINT_KIND \
                    or not isinstance(old.get("fields"), dict):
                raise PrtbakeError(f"checkpoint folder {f}: {_KEY_FILE} is not a prtbake checkpoint key; remove it")
            if old.get("key") != key:
                o = old["fields"]
                diff = [f"{n} {o.get(n)!r} there, {v!r} here" for n, v in fields_.items() if o.get(n) != v]
                diff += [f"{n} {o[n]!r} there, absent here" for n in o if n not in fields_]
                raise PrtbakeError(f"--resume: checkpoint folder {f} is from a different bake ("
                                   f"{'; '.join(diff) or 'key differs'}): rerun with its settings or remove it")
        self._key_json = json.dumps({"kind": _CHECKPOINT_KIND, "key": key, "fields": fields_}, indent=1).encode()
        self._made = f.is_dir()  # a new folder is made with the first finished chunk

    def _path(self, name: str, k: int) -> Path:
        return self.folder / f"{name}-{k:06d}.npz"

    def load(self, name: str, k: int, ids: np.ndarray, result_type):
        """The stored result of chunk k of pass ``name`` as a ``result_type``, or None (absent, unreadable, or
        not that chunk)."""
        p = self._path(name, k)
        if not p.is_file():
            return None
        try:
            with np.load(p, allow_pickle=False) as z:
                r = result_type(*_decode_result(z))
        except (OSError, ValueError, KeyError, TypeError, EOFError, zipfile.BadZipFile):
            return None
        return r if np.array_equal(r.ids, ids) else None

    def save(self, name: str, k: int, result: tuple) -> None:
        """Write chunk k of pass ``name`` (atomically; the folder and its key with the first chunk)."""
        if not self._made:
            self.folder.mkdir(exist_ok=True)
            write_bytes_atomic(self.folder / _KEY_FILE, self._key_json)
            self._made = True
        with atomic_output(self._path(name, k)) as tmp:
            np.savez(tmp, **_encode_result(result))


#: a checkpoint's own files: the key, chunk files, and atomic_output's temporaries of either
_CHECKPOINT_FILE = re.compile(r"^\.?(key\.json|(pilot|direct|bounce\d+|vismap)-\d{6}\.npz)(\..+)?$")


def remove_checkpoint(folder) -> None:
    """Remove a checkpoint folder made by :func:`bake` (only its own files; a folder holding others stays).

    Call it once the result is saved: :func:`bake` leaves the folder in
    place so that a failed save loses nothing (the CLI removes it after
    saving).
    """
    f = Path(folder)
    if not f.is_dir():
        return
    for p in f.iterdir():
        if p.is_file() and _CHECKPOINT_FILE.match(p.name):
            p.unlink()
    with contextlib.suppress(OSError):
        f.rmdir()
