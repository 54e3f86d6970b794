"""``prtbake bench probe``: time and peak memory of projecting a large lat-long probe.

The probe is synthesised here (a smooth sky gradient with noise, float32,
H × 2H × 3, seeded); nothing is read or written.  ``project_probe`` is timed
(median of the repeats) and its peak traced allocation measured with
:mod:`tracemalloc` (numpy reports its buffers to it) in a separate run, so the
tracing does not slow the timed ones.  The peer is the floor of any
projection that first converts the image to float64: ``image.astype(float64)``,
one full-size copy, timed and traced the same way in the same process.
"""

from __future__ import annotations

import time
import tracemalloc

import numpy as np

NAME = "probe"
HELP = "project_probe on a synthesised 8k x 4k float32 probe: time and peak memory, against one float64 copy"


def add_arguments(p):
    p.add_argument("--height", type=int, default=4096, help="probe height H (width 2H; default 4096: 8k x 4k)")
    p.add_argument("--bands", type=int, default=8, help="SH bands (default 8)")
    p.add_argument("--repeats", type=int, default=3, help="timed runs; the median is reported (default 3)")


def _probe(H: int) -> np.ndarray:
    rng = np.random.default_rng(20261218)
    img = np.zeros((H, 2 * H, 3), np.float32)
    rows = np.linspace(1.0, 0.1, H, dtype=np.float32)
    for k in range(3):  # channel by channel: the synthesis itself stays below one float32 channel of temporaries
        img[..., k] = rows[:, None] * (k + 1)
        img[..., k] += rng.random((H, 2 * H), dtype=np.float32) * 0.1
    return img


def _peak(fn) -> int:
    tracemalloc.start()
    try:
        tracemalloc.reset_peak()
        base = tracemalloc.get_traced_memory()[0]
        out = fn()
        peak = tracemalloc.get_traced_memory()[1] - base
        del out
    finally:
        tracemalloc.stop()
    return peak


def _median_time(fn, repeats: int) -> float:
    times = []
    for _ in range(repeats):
        t = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t)
    return float(np.median(times))


def run(args) -> int:
    from ..errors import PrtbakeError
    from ..lighting import project_probe

    if args.height < 2 or args.bands < 1 or args.repeats < 1:
        raise PrtbakeError("--height must be >= 2, --bands >= 1, --repeats >= 1")
    img = _probe(args.height)
    H, W = img.shape[:2]
    mb = 1024 * 1024
    ours = lambda: project_probe(img, args.bands)  # noqa: E731
    peer = lambda: img.astype(np.float64)  # noqa: E731
    t_ours, t_peer = _median_time(ours, args.repeats), _median_time(peer, args.repeats)
    m_ours, m_peer = _peak(ours), _peak(peer)
    print(f"probe {W}x{H} float32 RGB ({img.nbytes / mb:.0f} MiB), {args.bands} bands, "
          f"median of {args.repeats}")
    print(f"  project_probe        {t_ours:8.3f} s   peak {m_ours / mb:8.1f} MiB")
    print(f"  astype(float64) peer {t_peer:8.3f} s   peak {m_peer / mb:8.1f} MiB")
    print(f"  ratio ours/peer: time {t_ours / t_peer:.2f}, peak memory {m_ours / m_peer:.3f}; "
          f"peak / image size {m_ours / img.nbytes:.3f}")
    return 0
