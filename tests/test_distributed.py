"""The bake on a real Dask cluster (2 worker processes on loopback): same bytes, lost workers, resume.

No mocks: a module-scoped ``LocalCluster(n_workers=2, processes=True,
threads_per_worker=1)`` on 127.0.0.1 runs every distributed bake here; the
fixture closes it and checks that no worker process is left.
"""

import os
import re
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

distributed = pytest.importorskip("distributed")
psutil = pytest.importorskip("psutil")

from prtbake import bake as B  # noqa: E402
from prtbake import procedural  # noqa: E402
from prtbake.bake import bake, checkpoint_folder, remove_checkpoint  # noqa: E402
from prtbake.cli import main  # noqa: E402
from prtbake.errors import PrtbakeError  # noqa: E402
from prtbake.mesh import Mesh  # noqa: E402
from prtbake.transfer import load_transfer  # noqa: E402


def _mesh(floor_cells=40, coloured=False) -> Mesh:
    d = procedural.sphere_on_plane(3, floor_cells)
    alb = d["albedo"].copy()
    if coloured:
        alb[: len(alb) // 2] = [0.9, 0.3, 0.2]
    return Mesh.from_arrays(d["vertices"], d["faces"], d["normals"], alb)


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, processes=True, threads_per_worker=1, host="127.0.0.1",
                                       dashboard_address=":0")
    c = distributed.Client(cluster, set_as_default=False)
    pids = set(c.run(os.getpid).values())
    try:
        yield c
    finally:
        try:
            pids |= set(c.run(os.getpid).values())
        except Exception:  # noqa: BLE001 - collecting pids only
            pass
        c.close()
        cluster.close()
        deadline = time.monotonic() + 10.0
        while time.monotonic() < deadline and any(_alive(p) for p in pids):
            time.sleep(0.1)
        left = [(p, " ".join(psutil.Process(p).cmdline())) for p in pids if _alive(p)]
        assert not left, f"a Dask worker process outlived the cluster: {left}"


def _workers_here() -> set:
    """Live child processes of this one, less multiprocessing's helpers (resource tracker, forkserver),
    which live as long as the interpreter."""
    out = set()
    for p in psutil.Process().children(recursive=True):
        try:
            cmd = " ".join(p.cmdline())
        except psutil.Error:
            continue
        if _alive(p.pid) and "resource_tracker" not in cmd and "forkserver" not in cmd:
            out.add(p.pid)
    return out


def _alive(pid: int) -> bool:
    try:
        return psutil.Process(pid).status() != psutil.STATUS_ZOMBIE
    except psutil.NoSuchProcess:
        return False


def _same(a, b):
    assert a.transfer.dtype == b.transfer.dtype and a.transfer.shape == b.transfer.shape
    assert np.array_equal(a.transfer, b.transfer)
    assert a.transfer.tobytes() == b.transfer.tobytes()
    assert (a.visibility is None) == (b.visibility is None)
    if a.visibility is not None:
        assert a.visibility.bits.tobytes() == b.visibility.bits.tobytes()


CASES = {
    "shadowed": (dict(mode="shadowed", samples=64), False),
    "interreflected-coloured": (dict(mode="interreflected", samples=32, bounces=2), True),
    "samples-auto": (dict(mode="shadowed", samples="auto", tol=0.05), False),
    "bands-auto": (dict(mode="shadowed", samples=32, n_bands="auto"), True),
    "visibility": (dict(mode="shadowed", samples=32, visibility=16), False),
    "visibility-coarse-to-fine": (dict(mode="shadowed", samples=32, visibility=64), False),
}


@pytest.mark.parametrize("case", list(CASES))
def test_same_bytes_as_threaded_bake(client, case):
    kw, coloured = CASES[case]
    mesh = _mesh(coloured=coloured)
    ref = bake(mesh, seed=3, workers=2, **kw)
    got = bake(mesh, seed=3, scheduler=client, **kw)
    _same(ref, got)
    assert ref.meta["timing"]["route"] == "threads" and got.meta["timing"]["route"] == "dask"
    assert got.meta["rays"] == ref.meta["rays"]
    assert got.meta["n_bands"] == ref.meta["n_bands"]
    assert got.meta["eps"] == ref.meta["eps"] and got.meta["mesh_hash"] == ref.meta["mesh_hash"]


def test_scheduler_address_string(client):
    """An address string: bake connects its own Client and closes it; the cluster stays up."""
    mesh = _mesh(coloured=True)
    ref = bake(mesh, samples=32, seed=1, workers=1)
    got = bake(mesh, samples=32, seed=1, scheduler=client.scheduler.address)
    _same(ref, got)
    assert len(client.nthreads()) == 2


def test_progress_counts_chunks(client):
    mesh = _mesh()
    seen = []
    r = bake(mesh, mode="interreflected", bounces=1, samples=16, scheduler=client,
             progress=lambda done, total: seen.append((done, total)))
    n = -(-r.meta["vertices_baked"] // B.CHUNK_VERTICES)
    assert seen == [(i + 1, 2 * n) for i in range(2 * n)]


def test_killed_worker_costs_only_its_chunks(client):
    """SIGKILL one worker process after 3 chunks: Dask re-runs its chunks, the result is the same."""
    mesh = _mesh(floor_cells=80)  # 15 chunks
    kw = dict(mode="interreflected", bounces=1, samples=128, seed=5)
    ref = bake(mesh, workers=2, **kw)
    pids = client.run(os.getpid)  # worker address -> pid
    killed = []

    def kill_one(done, total):
        if done == 3:  # a worker that is running a chunk right now
            busy = {a: [k for k in ks if str(k).startswith("prtbake-")] for a, ks in client.processing().items()}
            addr = max(busy, key=lambda a: len(busy[a]))
            os.kill(pids[addr], signal.SIGKILL)
            killed.append((pids[addr], busy[addr]))

    got = bake(mesh, scheduler=client, progress=kill_one, **kw)
    assert killed, "the bake finished before the kill"
    victim, lost = killed[0]
    assert lost, "the killed worker held no chunk"
    assert not _alive(victim)
    _same(ref, got)
    client.wait_for_workers(2, timeout=30)  # the nanny restarted it for the next tests
    assert victim not in client.run(os.getpid).values()


class _Stop(KeyboardInterrupt):
    pass


def _interrupt_after(n):
    def cb(done, total):
        if done == n:
            raise _Stop
    return cb


def _chunk_files(folder):
    """The finished chunk files (not atomic_output's hidden temporaries of ones being written)."""
    return sorted(p.name for p in folder.iterdir() if p.suffix == ".npz" and not p.name.startswith("."))


@pytest.mark.parametrize("route", ["threads", "dask"])
def test_resume_after_interrupt(client, tmp_path, route):
    """Interrupt the client after some chunks; --resume re-does only the missing ones, same bytes."""
    mesh = _mesh(coloured=True)  # 5 chunks
    kw = dict(mode="interreflected", bounces=1, samples=32, seed=2)
    where = dict(scheduler=client) if route == "dask" else dict(workers=2)
    ref = bake(mesh, workers=2, **kw)
    folder = checkpoint_folder(tmp_path / "out.npz")
    with pytest.raises(_Stop):
        bake(mesh, checkpoint=folder, progress=_interrupt_after(7), **where, **kw)  # direct pass + 2 bounce chunks
    files = _chunk_files(folder)
    assert len(files) == 7 and sum(f.startswith("direct-") for f in files) == 5
    assert (folder / "key.json").is_file()
    with pytest.raises(PrtbakeError, match="--resume"):  # an existing folder needs resume
        bake(mesh, checkpoint=folder, **where, **kw)
    got = bake(mesh, checkpoint=folder, resume=True, **where, **kw)
    _same(ref, got)
    assert got.meta["timing"]["chunks_resumed"] == 7
    assert got.meta["timing"]["chunks_run"] == 10 - 7
    assert got.meta["rays"] == ref.meta["rays"]
    remove_checkpoint(folder)
    assert not folder.exists()


def test_resume_samples_auto(client, tmp_path):
    """Pilot states survive the checkpoint: interrupted in pass 2 of samples="auto", resumed equal."""
    mesh = _mesh()
    kw = dict(samples="auto", tol=0.05, seed=4)
    ref = bake(mesh, workers=2, **kw)
    folder = tmp_path / "ck"
    with pytest.raises(_Stop):
        bake(mesh, checkpoint=folder, scheduler=client, progress=_interrupt_after(6), **kw)
    got = bake(mesh, checkpoint=folder, resume=True, workers=1, **kw)  # resumed on the other route
    _same(ref, got)
    assert got.meta["timing"]["chunks_resumed"] == 6 and got.meta["timing"]["chunks_run"] == 4


def test_resume_refuses_a_different_bake(tmp_path):
    mesh = _mesh()
    folder = tmp_path / "ck"
    with pytest.raises(_Stop):
        bake(mesh, samples=16, seed=1, checkpoint=folder, workers=1, progress=_interrupt_after(2))
    with pytest.raises(PrtbakeError, match=r"different bake \(seed 1 there, 2 here\)"):
        bake(mesh, samples=16, seed=2, checkpoint=folder, resume=True)
    with pytest.raises(PrtbakeError, match="samples 16 there, 32 here"):
        bake(mesh, samples=32, seed=1, checkpoint=folder, resume=True)
    other = _mesh(coloured=True)  # same geometry, other albedo
    with pytest.raises(PrtbakeError, match="mesh_normals_albedo"):
        bake(other, samples=16, seed=1, checkpoint=folder, resume=True)
    # the folder is untouched by the refusals; the matching bake resumes it
    assert len(_chunk_files(folder)) == 2
    got = bake(mesh, samples=16, seed=1, checkpoint=folder, resume=True)
    assert got.meta["timing"]["chunks_resumed"] == 2
    (folder / "notes.txt").write_text("mine")
    (folder / ".direct-000001.npz.k2j4x.npz").write_bytes(b"")  # a temporary left by a killed client
    remove_checkpoint(folder)  # only its own files go
    assert [p.name for p in folder.iterdir()] == ["notes.txt"]


def test_bad_arguments():
    mesh = _mesh(floor_cells=4)
    with pytest.raises(ValueError, match="resume"):
        bake(mesh, samples=4, resume=True)
    with pytest.raises(TypeError, match="scheduler"):
        bake(mesh, samples=4, scheduler=3)
    with pytest.raises(ValueError, match="dask_workers"):
        bake(mesh, samples=4, scheduler="local", dask_workers=0)


# ----------------------------------------------------------------------------
# CLI
# ----------------------------------------------------------------------------
@pytest.fixture(scope="module")
def mesh_file(tmp_path_factory):
    path = tmp_path_factory.mktemp("mesh") / "sphere.ply"
    procedural.write_mesh_ply(path, procedural.sphere_on_plane(3, 40))
    return path


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_cli_unreachable_scheduler(mesh_file, tmp_path, monkeypatch, capsys):
    from prtbake import distributed as D

    monkeypatch.setattr(D, "CONNECT_TIMEOUT", 1.0)
    out = tmp_path / "out.npz"
    out.write_bytes(b"the user's file")
    rc = main(["bake", str(mesh_file), "-o", str(out), "--samples", "8", "--quiet",
               "--scheduler", f"tcp://127.0.0.1:{_free_port()}"])
    err = capsys.readouterr().err
    assert rc == 2
    assert err.startswith("prtbake: error: --scheduler tcp://127.0.0.1:") and "cannot reach" in err
    assert len(err.strip().splitlines()) == 1
    assert out.read_bytes() == b"the user's file"
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out.npz"]  # no checkpoint folder, no temp file


@pytest.mark.parametrize("argv, msg", [
    (["--dask-workers", "0"], "--dask-workers must be between 1 and 4096, got 0"),
    (["--dask-workers", "2", "--scheduler", "tcp://127.0.0.1:1"], "--dask-workers sizes a local cluster"),
    (["--scheduler", "local", "--workers", "2"], "--workers sets this machine's threads"),
    (["--resume", "--no-checkpoint"], "--resume needs the checkpoint"),
    (["--scheduler", " "], "--scheduler must be 'local' or a Dask scheduler address"),
])
def test_cli_bad_flags(mesh_file, tmp_path, capsys, argv, msg):
    out = tmp_path / "out.npz"
    assert main(["bake", str(mesh_file), "-o", str(out), "--quiet", *argv]) == 2
    assert msg in capsys.readouterr().err
    assert not out.exists()


def test_cli_scheduler_same_file_and_resume(client, mesh_file, tmp_path, capsys):
    """--scheduler ADDR writes the same transfer as the threaded CLI; --resume continues a folder."""
    ref_out, out = tmp_path / "ref.npz", tmp_path / "out.npz"
    args = ["bake", str(mesh_file), "--samples", "32", "--seed", "6", "--quiet"]
    assert main([*args, "-o", str(ref_out), "--workers", "2"]) == 0
    assert main([*args, "-o", str(out), "--scheduler", client.scheduler.address]) == 0
    ref, got = load_transfer(ref_out), load_transfer(out)
    _same(ref, got)
    assert not checkpoint_folder(out).exists()  # removed once the output was saved
    # an interrupted bake's folder (the API's, same settings), continued by the CLI
    out2 = tmp_path / "out2.npz"
    from prtbake.mesh import load_mesh

    with pytest.raises(_Stop):
        bake(load_mesh(mesh_file), samples=32, seed=6, checkpoint=checkpoint_folder(out2),
             progress=_interrupt_after(2), scheduler=client)
    assert main([*args, "-o", str(out2), "--scheduler", client.scheduler.address]) == 2
    assert "exists" in capsys.readouterr().err and not out2.exists()
    assert main(["bake", str(mesh_file), "--samples", "32", "--seed", "6", "-o", str(out2),
                 "--scheduler", client.scheduler.address, "--resume"]) == 0
    assert "resumed 2 chunks" in capsys.readouterr().err
    _same(ref, load_transfer(out2))
    assert not checkpoint_folder(out2).exists()


def test_cli_local_cluster(mesh_file, tmp_path):
    """--dask-workers 2 starts a LocalCluster here, bakes, and leaves no process behind."""
    before = _workers_here()
    ref_out, out = tmp_path / "ref.npz", tmp_path / "out.npz"
    args = ["bake", str(mesh_file), "--samples", "16", "--quiet"]
    assert main([*args, "-o", str(ref_out), "--workers", "1"]) == 0
    assert main([*args, "-o", str(out), "--dask-workers", "2", "--no-checkpoint"]) == 0
    _same(load_transfer(ref_out), load_transfer(out))
    deadline = time.monotonic() + 10.0
    while time.monotonic() < deadline:
        left = _workers_here() - before
        if not left:
            break
        time.sleep(0.1)
    assert not left


def test_cli_sigint_then_resume(client, tmp_path, capsys):
    """SIGINT the CLI client mid-bake (a real interrupt): exit 130, no output, finished chunks kept;
    --resume finishes with the same bytes and re-does only the missing chunks."""
    mesh_path = tmp_path / "big.ply"
    procedural.write_mesh_ply(mesh_path, procedural.sphere_on_plane(3, 80))  # 15 chunks a pass
    out, ref_out = tmp_path / "out.npz", tmp_path / "ref.npz"
    args = ["bake", str(mesh_path), "--mode", "interreflected", "--bounces", "2", "--samples", "256", "--quiet"]
    folder = checkpoint_folder(out)
    root = Path(__file__).resolve().parents[1]
    env = dict(os.environ, PYTHONPATH=os.pathsep.join([str(root), os.environ.get("PYTHONPATH", "")]))
    proc = subprocess.Popen([sys.executable, "-m", "prtbake.cli", *args, "-o", str(out),
                             "--scheduler", client.scheduler.address], env=env, cwd=tmp_path,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        deadline = time.monotonic() + 60.0
        while time.monotonic() < deadline and proc.poll() is None:
            if folder.is_dir() and len(_chunk_files(folder)) >= 2:
                proc.send_signal(signal.SIGINT)
                break
            time.sleep(0.01)
        _, err = proc.communicate(timeout=60)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 130, err.decode()
    assert not out.exists()
    kept = _chunk_files(folder)
    assert 2 <= len(kept) < 45
    assert main([*args, "-o", str(ref_out), "--workers", "2"]) == 0
    assert main([*args[:-1], "-o", str(out), "--scheduler", client.scheduler.address, "--resume"]) == 0
    assert f"resumed {len(kept)} chunks" in capsys.readouterr().err
    _same(load_transfer(ref_out), load_transfer(out))
    assert not folder.exists()


def test_bench_dask_runs(mesh_file, capsys):
    """`prtbake bench dask` on a small mesh: every route prints, the bytes are measured."""
    assert main(["bench", "dask", "--mesh", str(mesh_file), "--samples", "16", "--repeats", "1",
                 "--dask-workers", "1", "--workers", "1"]) == 0
    out = capsys.readouterr().out
    assert "threads (1)" in out and "dask LocalCluster (1 proc x 1 thr)" in out
    assert "plan inputs (once per worker)" in out and "result rows of one chunk (512 vertices)" in out


@pytest.mark.parametrize("changed, module", [("bake/trace.py", "prtbake.bake.trace"),
                                            ("sampling.py", "prtbake.sampling"),
                                            ("rotation/batch.py", "prtbake.rotation.batch")])
def test_refuses_workers_with_other_prtbake_code(tmp_path, changed, module):
    """A worker importing a copy of prtbake with one changed line in any module a chunk runs — the
    baker's own or one it imports, as sampling.py and the rotation package — is refused, naming that module."""
    import shutil

    copy = tmp_path / "site"
    shutil.copytree(Path(B.__file__).parents[1], copy / "prtbake", ignore=shutil.ignore_patterns("__pycache__"))
    with open(copy / "prtbake" / changed, "a") as fh:
        fh.write("\n# a changed line\n")
    cluster = distributed.LocalCluster(n_workers=0, processes=True, host="127.0.0.1", dashboard_address=":0")
    env = dict(os.environ, PYTHONPATH=str(copy))
    worker = subprocess.Popen([sys.executable, "-m", "distributed.cli.dask_worker", cluster.scheduler_address,
                               "--nthreads", "1", "--no-nanny", "--no-dashboard"], env=env, cwd=tmp_path,
                              stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    try:
        with pytest.raises(PrtbakeError, match=rf"Dask worker tcp://127\.0\.0\.1:\d+ runs other prtbake code "
                                               rf"\({re.escape(module)} sha256 [0-9a-f]{{16}} there, "
                                               rf"[0-9a-f]{{16}} here\)"):
            bake(_mesh(floor_cells=4), samples=4, scheduler=cluster.scheduler_address)
    finally:
        worker.terminate()
        worker.wait(timeout=30)
        cluster.close()


def test_code_digests_follow_every_import():
    """The digest covers the modules a chunk's work imports, function-level imports included."""
    from prtbake.codehash import code_digests, first_difference

    d = code_digests("prtbake.bake")
    for name in ("prtbake.bake", "prtbake.sampling", "prtbake.rotation", "prtbake.sh", "prtbake.raycast",
                 "prtbake.mesh"):
        assert name in d or any(k.startswith(name + ".") for k in d), name
    assert "prtbake.viewer.server" not in d and "prtbake.study" not in d  # not what a chunk runs
    other = dict(d, **{"prtbake.sampling": "0" * 64})
    assert first_difference(d, other) == ("prtbake.sampling", "0" * 64, d["prtbake.sampling"])
    assert first_difference(d, dict(d)) is None
