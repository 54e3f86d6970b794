"""``prtbake regress [--update] [--scene NAME]``: re-render the bundled scenes against their goldens."""

from __future__ import annotations

from pathlib import Path

from ..errors import PrtbakeError


def register(sub):
    p = sub.add_parser("regress", help="re-render every scene in scenes/ and compare with its golden images",
                       description="Bake, relight and render every scene in scenes/ and compare each image with "
                                   "its golden (relative RMSE and bad-pixel fraction, tolerances in the scene "
                                   "file); write image/reference/difference files for failures and exit 1.")
    p.add_argument("--scene", action="append", default=None, metavar="NAME",
                   help="only this scene (repeatable; default every scene)")
    p.add_argument("--update", action="store_true", help="rewrite the golden images instead of comparing")
    p.add_argument("--scenes", default=None, metavar="DIR",
                   help="scene folder (default: the bundled scenes, a checkout's scenes/)")
    p.add_argument("--golden", default=None, metavar="DIR",
                   help="golden folder (default: the bundled goldens, a checkout's tests/golden/; --update on an "
                        "installed prtbake needs it)")
    p.add_argument("--failures", default="regress-failures", metavar="DIR",
                   help="where failure images go (default regress-failures/)")
    p.add_argument("--workers", type=int, default=None, help="bake workers (results do not depend on it)")
    p.add_argument("--regenerate-assets", action="store_true",
                   help="first rewrite the scenes' procedural meshes and probes (python -m prtbake.procedural)")
    p.add_argument("--progress", action="store_true", help="show the bake progress bars")
    p.add_argument("--split", action="store_true",
                   help="bake visibility maps and split the probes' compact lights out of SH; only the "
                        "ground-truth checks run (the goldens hold SH images)")
    p.set_defaults(func=run)


def run(args) -> int:
    from ..regress import regress
    from ..scenes import list_scenes, scenes_dir

    if args.workers is not None and args.workers < 1:
        raise PrtbakeError(f"--workers must be >= 1, got {args.workers}")
    folder = Path(args.scenes) if args.scenes else scenes_dir()
    if args.regenerate_assets:
        from ..bundled import checkout_folder
        from ..procedural import write_assets

        write_assets(folder if args.scenes else checkout_folder("scenes", "--regenerate-assets", "--scenes DIR"))
    files = list_scenes(folder)
    if args.scene:
        by_name = {p.stem: p for p in files}
        unknown = [n for n in args.scene if n not in by_name]
        if unknown:
            raise PrtbakeError(f"--scene {unknown[0]!r}: no such scene in {folder} (known: {', '.join(by_name)})")
        files = [by_name[n] for n in args.scene]
    if not files:
        raise PrtbakeError(f"no scene files (*.toml) in {folder}")
    res = regress(files, golden=args.golden, update=args.update, failures=args.failures, workers=args.workers,
                  progress=args.progress, split=args.split)
    if args.update:
        print(f"updated {len(res.updated)} golden images")
        return 0
    checks = res.comparisons + res.ground_truth
    n_fail = sum(not c.passed for c in checks) + len(res.missing)
    print(f"{len(checks) - sum(not c.passed for c in checks)} passed, {n_fail} failed")
    return 0 if res.passed else 1
