"""The command line's plumbing: help, discovery, one-line errors."""

import subprocess
import sys
from pathlib import Path

from prtbake.cli import main

ROOT = Path(__file__).resolve().parents[1]


def test_help_runs_as_script():
    r = subprocess.run([sys.executable, str(ROOT / "cli.py"), "--help"], capture_output=True, text=True,
                       cwd=ROOT, check=False)
    assert r.returncode == 0
    assert "bench" in r.stdout and "study" in r.stdout


def test_help_runs_as_a_module(tmp_path):
    r = subprocess.run([sys.executable, "-m", "prtbake", "--version"], capture_output=True, text=True,
                       cwd=tmp_path, check=False)
    assert r.returncode == 0 and r.stdout.startswith("prtbake ")


def test_no_command_prints_help(capsys):
    assert main([]) == 0
    assert "usage" in capsys.readouterr().out


def test_unknown_command_exits_nonzero(capsys):
    try:
        code = main(["no-such-command"])
    except SystemExit as exc:  # argparse reports unknown choices itself
        code = exc.code
    assert code != 0


def test_a_missing_optional_dependency_is_one_line_naming_its_extra(tmp_path, monkeypatch, capsys):
    monkeypatch.setitem(sys.modules, "mpmath", None)  # `import mpmath` now raises ModuleNotFoundError
    assert main(["study", "normalisation", "--quick", "-o", str(tmp_path / "st")]) == 2
    err = capsys.readouterr().err
    assert err == ("prtbake: error: study normalisation needs mpmath, from the 'study' extra: "
                   "pip install 'prtbake[study]'\n")


def _third_party_imports():
    """Top-level names of every absolute import in the package that is not the standard library or prtbake."""
    import ast

    seen = set()
    for p in (ROOT / "prtbake").rglob("*.py"):
        for node in ast.walk(ast.parse(p.read_text(), str(p))):
            if isinstance(node, ast.Import):
                names = [a.name for a in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names = [node.module]
            else:
                continue
            seen |= {n.split(".")[0] for n in names}
    return sorted(seen - set(sys.stdlib_module_names) - {"prtbake"})


def test_every_optional_import_is_a_base_dependency_or_in_an_extra():
    """What the base install lacks must be named by the one-line error, so every import maps to a distribution."""
    from importlib.metadata import requires

    from prtbake.cli import distribution_of, extras_providing, requirement_name

    base = {requirement_name(r) for r in requires("prtbake") if "extra ==" not in r}
    for module in _third_party_imports():
        if distribution_of(module) in base:
            continue
        assert extras_providing(module), f"{module} is imported but neither a base dependency nor in an extra"
