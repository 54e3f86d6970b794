"""``prtbake study all``: regenerate every study from scratch, one subfolder each."""

from __future__ import annotations

import argparse
import time
from pathlib import Path

from . import kit

NAME = "all"
HELP = "run every study (one subfolder each) and write an index with run times"


def add_arguments(p):
    p.add_argument("--only", nargs="*", default=None, metavar="NAME", help="run just these studies")


def _studies():
    from ..cli import discover

    for mod in discover("prtbake.study"):
        if getattr(mod, "NAME", None) not in (None, NAME) and hasattr(mod, "run"):
            yield mod


def run(args) -> int:
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    rows, failed = [], []
    for mod in _studies():
        if args.only and mod.NAME not in args.only:
            continue
        p = argparse.ArgumentParser(prog=f"prtbake study {mod.NAME}")
        p.add_argument("-o", "--out")
        p.add_argument("--quick", action="store_true")
        mod.add_arguments(p)
        sub = p.parse_args(["-o", str(out / mod.NAME)] + (["--quick"] if args.quick else []))
        print(f"== study {mod.NAME} ==", flush=True)
        t0 = time.perf_counter()
        rc = int(mod.run(sub) or 0)
        dt = time.perf_counter() - t0
        rows.append((mod.NAME, dt, rc))
        if rc:
            failed.append(mod.NAME)
    lines = ["# prtbake studies", "", "| study | seconds | status | summary |", "|---|---:|---|---|"]
    for name, dt, rc in rows:
        mds = sorted((out / name).glob("*.md"))
        link = ", ".join(f"[{m.name}]({name}/{m.name})" for m in mds) or "—"
        lines.append(f"| {name} | {dt:.1f} | {'ok' if rc == 0 else f'exit {rc}'} | {link} |")
    lines.append("")
    lines.append(f"Total: {sum(r[1] for r in rows):.1f} s{' (quick)' if args.quick else ''}.")
    kit.write_text(out / "index.md", "\n".join(lines) + "\n")
    print("\n".join(lines))
    return 1 if failed else 0
