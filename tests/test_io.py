"""File output: atomic writes leave the user's file untouched and no debris; the .npz writer round-trips."""

import numpy as np
import pytest

from prtbake.io import atomic_output, write_bytes_atomic


def test_success_replaces(tmp_path):
    p = tmp_path / "out.bin"
    p.write_bytes(b"old")
    write_bytes_atomic(p, b"new")
    assert p.read_bytes() == b"new"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.bin"]


def test_failure_keeps_old_file_and_leaves_no_temp(tmp_path):
    p = tmp_path / "out.npz"
    p.write_bytes(b"precious")
    with pytest.raises(RuntimeError):
        with atomic_output(p) as tmp:
            assert tmp.suffix == ".npz" and tmp.parent == tmp_path
            tmp.write_bytes(b"half")
            raise RuntimeError("interrupted")
    assert p.read_bytes() == b"precious"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.npz"]


def test_missing_folder_is_a_clear_error(tmp_path):
    with pytest.raises(FileNotFoundError, match="output folder does not exist"):
        with atomic_output(tmp_path / "nope" / "x.exr"):
            pass


def test_new_file_gets_umask_permissions(tmp_path):
    import os

    umask = os.umask(0o022)
    try:
        write_bytes_atomic(tmp_path / "a.bin", b"x")
    finally:
        os.umask(umask)
    assert (tmp_path / "a.bin").stat().st_mode & 0o777 == 0o644


def test_write_npz_round_trips_and_compresses_only_integers(tmp_path):
    import zipfile

    from prtbake.io import write_npz

    rng = np.random.default_rng(7)
    arrays = {"f32": rng.random((50, 16), dtype=np.float32), "f64": rng.random((50, 3)),
              "ints": np.repeat(np.arange(10, dtype=np.int64), 30), "meta": np.array('{"a": 1}'),
              "empty": np.zeros((0, 3), np.int64), "flags": np.ones(40, bool)}
    p1, p2 = tmp_path / "a.npz", tmp_path / "b.npz"
    for p in (p1, p2):
        with open(p, "wb") as fh:
            write_npz(fh, arrays)
    assert p1.read_bytes() == p2.read_bytes()  # fixed timestamps: equal arrays, equal bytes
    with np.load(p1, allow_pickle=False) as z:
        assert sorted(z.files) == sorted(arrays)
        for k, a in arrays.items():
            assert z[k].dtype == a.dtype and np.array_equal(z[k], a)
    with zipfile.ZipFile(p1) as zf:
        kinds = {i.filename: i.compress_type for i in zf.infolist()}
    assert kinds["f32.npy"] == kinds["f64.npy"] == zipfile.ZIP_STORED
    assert kinds["ints.npy"] == kinds["meta.npy"] == kinds["flags.npy"] == zipfile.ZIP_DEFLATED
    with pytest.raises(TypeError, match="object"):
        with open(tmp_path / "c.npz", "wb") as fh:
            write_npz(fh, {"o": np.array([None])})


def test_transfer_files_written_by_savez_compressed_still_load(tmp_path):
    """Files from before the stored-float writer (every member deflated) load to the same arrays."""
    from prtbake import procedural
    from prtbake.bake import bake
    from prtbake.mesh import Mesh
    from prtbake.transfer import load_transfer, save_transfer

    d = procedural.sphere_on_plane(2, 6)
    tf = bake(Mesh.from_arrays(d["vertices"], d["faces"], d["normals"], d["albedo"]), samples=16, workers=1)
    new = save_transfer(tmp_path / "new.npz", tf)
    with np.load(new, allow_pickle=False) as z:
        members = {k: z[k] for k in z.files}
    np.savez_compressed(tmp_path / "old.npz", **members)
    x, y = load_transfer(new), load_transfer(tmp_path / "old.npz")
    for k in ("transfer", "vertices", "faces", "normals", "albedo", "vertex_node", "vertex_index"):
        assert np.array_equal(getattr(x, k), getattr(y, k))
    assert x.meta == y.meta
