"""How much a bake depends on the CPU's kernels: bake and relight every bundled scene, then compare two runs.

    python scripts/kernel_variation.py run OUT_DIR          # under the environment you give it, e.g.
    NPY_DISABLE_CPU_FEATURES=X86_V3 python scripts/kernel_variation.py run OUT2
    python scripts/kernel_variation.py compare OUT_DIR OUT2

``run`` bakes each scene of ``scenes/`` shadowed (128 samples), interreflected (64) and with
``--samples auto --tol 0.1``, and relights the shadowed transfer under the sky probe turned by
30°, 10°; ``compare`` prints, per output, whether the arrays are bit-identical, how many values
differ and by how much.  Use it to measure a change of numpy's SIMD level
(``NPY_DISABLE_CPU_FEATURES``) or, as a one-off measurement outside the tests and CI, of
OpenBLAS's kernel (``OPENBLAS_CORETYPE``); docs/baking.md records what it measured.
"""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np

try:
    import tomllib
except ImportError:  # Python 3.10
    import tomli as tomllib

ROOT = Path(__file__).resolve().parents[1]


def run(out: Path) -> None:
    out.mkdir(parents=True, exist_ok=True)
    cli = [sys.executable, str(ROOT / "cli.py")]
    for toml in sorted((ROOT / "scenes").glob("*.toml")):
        mesh = ROOT / "scenes" / tomllib.loads(toml.read_text())["mesh"]
        s = toml.stem
        for tag, extra in (("sh", ["--samples", "128"]), ("ir", ["--samples", "64", "--mode", "interreflected"]),
                           ("auto", ["--samples", "auto", "--tol", "0.1"])):
            subprocess.run([*cli, "bake", str(mesh), "-o", str(out / f"{s}-{tag}.npz"), "--quiet", *extra], check=True)
        subprocess.run([*cli, "relight", str(out / f"{s}-sh.npz"), "--probe", str(ROOT / "scenes/probes/sky.exr"),
                        "--rotate=30,10,0", "-o", str(out / f"{s}-rl.npz")], check=True, stdout=subprocess.DEVNULL)


def compare(a_dir: Path, b_dir: Path) -> None:
    for f in sorted(a_dir.glob("*.npz")):
        a, b = np.load(f, allow_pickle=False), np.load(b_dir / f.name, allow_pickle=False)
        key = "transfer" if "transfer" in a else "radiance"
        x, y = a[key], b[key]
        scale = float(np.abs(x.astype(np.float64)).max()) or 1.0
        rel = float(np.abs(x.astype(np.float64) - y).max()) / scale
        nd = int(np.count_nonzero(x != y))
        print(f"{f.name:18s} {key:9s} identical={str(nd == 0):5s} differing {nd:7d} of {x.size:<7d} "
              f"max |diff| / max |value| {rel:.2e}")


if __name__ == "__main__":
    if len(sys.argv) == 3 and sys.argv[1] == "run":
        run(Path(sys.argv[2]))
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        compare(Path(sys.argv[2]), Path(sys.argv[3]))
    else:
        sys.exit(__doc__)
