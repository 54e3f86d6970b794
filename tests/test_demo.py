"""`prtbake demo` started from a shell prints next steps that run, as printed, in that shell."""

import os
import re
import shlex
import signal
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
DEMO_ARGS = ["demo", "-o", "out dir", "--frames", "1", "--size", "32x24", "--gt-samples", "0", "--quiet"]


def _env():
    env = dict(os.environ)
    env.pop("DISPLAY", None)  # `view` must not open a browser
    env.pop("WAYLAND_DISPLAY", None)
    return env


def _typed(tmp_path, how):
    """The words a user types in ``tmp_path`` to start prtbake ``how``, relative paths as typed."""
    python = os.path.relpath(sys.executable, tmp_path)  # e.g. ../../work/p/.venv/bin/python
    if how == "checkout launcher":
        return [python, os.path.relpath(ROOT / "cli.py", tmp_path)]
    if how == "module":
        return [python, "-m", "prtbake"]
    script = Path(sys.executable).parent / "prtbake"
    if not script.is_file():
        pytest.skip(f"no installed prtbake command beside {sys.executable}")
    return [os.path.relpath(script, tmp_path)]


def _next_steps(stdout):
    lines = stdout.splitlines()
    return [ln.strip() for ln in lines[lines.index("next:") + 1:]]


def _run_view(argv, cwd):
    """Start a printed `view` line (a free port, no browser), wait for its URL, stop it with SIGTERM."""
    proc = subprocess.Popen(argv + ["--port", "0", "--no-browser"], cwd=cwd, env=_env(), text=True,
                            stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    try:
        seen = []
        for line in proc.stdout:
            seen.append(line)
            if re.search(r"serving http://127\.0\.0\.1:\d+/", line):
                break
        assert seen and "serving" in seen[-1], (seen, proc.stderr.read() if proc.poll() is not None else "")
        proc.send_signal(signal.SIGTERM)
        out, err = proc.communicate(timeout=30)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()
    assert proc.returncode == 0 and "stopped" in out, err


@pytest.mark.slow
@pytest.mark.parametrize("how", ["checkout launcher", "module", "installed command"])
def test_the_demo_prints_commands_that_run_as_printed(tmp_path, how):
    typed = _typed(tmp_path, how)
    r = subprocess.run(["bash", "-c", shlex.join(typed + DEMO_ARGS)], cwd=tmp_path, env=_env(), text=True,
                       capture_output=True, timeout=300)
    assert r.returncode == 0, r.stderr
    steps = _next_steps(r.stdout)
    assert [shlex.split(s, comments=True)[len(typed)] for s in steps] == ["view", "relight", "render", "render",
                                                                         "probe", "regress"]
    for line in steps:
        argv = shlex.split(line, comments=True)
        assert argv[:len(typed)] == typed or (how == "installed command" and argv[0] == "prtbake"), line
        command = argv[len(typed)]
        if how != "checkout launcher" and command != "render":
            continue  # every line once for the README's way in; the other ways share all but the prefix
        if command == "view":
            _run_view(argv, tmp_path)
        else:
            done = subprocess.run(["bash", "-c", line], cwd=tmp_path, env=_env(), text=True, capture_output=True,
                                  timeout=600)
            assert done.returncode == 0, (line, done.stderr)
    assert (tmp_path / "out dir" / "view.png").is_file() and (tmp_path / "out dir" / "view_truth.png").is_file()
