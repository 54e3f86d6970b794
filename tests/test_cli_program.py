"""The command's process entry point: main()'s exit status, then the process's objects frozen for a quick exit."""

import gc
import subprocess
import sys

from prtbake.cli import program


def test_program_returns_mains_status_and_freezes(tmp_path, monkeypatch, capsys):
    monkeypatch.setattr(sys, "argv", ["prtbake", "bake", str(tmp_path / "none.obj"), "-o", str(tmp_path / "o.npz")])
    gc.unfreeze()
    assert gc.get_freeze_count() == 0
    try:
        assert program() == 2
        assert gc.get_freeze_count() > 0
    finally:
        gc.unfreeze()  # this test's process goes on
    assert "mesh file not found" in capsys.readouterr().err


def test_python_m_prtbake_runs_it():
    r = subprocess.run([sys.executable, "-m", "prtbake", "--version"], capture_output=True, text=True)
    assert r.returncode == 0 and r.stdout.startswith("prtbake ")
