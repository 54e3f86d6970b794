"""What the studies write: CSV, markdown and PNG charts, every file atomically.

Each writer goes through :func:`prtbake.io.atomic_output`, so a study that
fails (or is interrupted) leaves no half-written file and never touches
what an earlier run wrote.  matplotlib is an optional extra: :func:`pyplot`
is the one way the studies get it, and its absence is a one-line error
naming the ``study`` extra, raised before a study does any work.
"""

from __future__ import annotations

import csv
import io
import math
from pathlib import Path

from ...errors import PrtbakeError
from ...io import atomic_output

__all__ = ["out_dir", "write_csv", "read_csv", "write_text", "pyplot", "save_figure", "save_png", "finish_figure",
           "fmt"]


def out_dir(args) -> Path:
    """The study's output folder ``args.out``, created if missing."""
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    return out


def write_csv(path, header, rows, *, digits: int | None = 6, line_end: str = "\r\n") -> Path:
    """Write ``rows`` under ``header`` to ``path`` atomically; returns the path.

    Parameters
    ----------
    path : str or Path
    header : sequence of column names
    rows : iterable of sequences, one per row
    digits : int or None
        Significant digits of the float cells (``f"{x:.{digits}g}"``; NaN and
        infinities as ``nan``, ``inf``); None writes every cell as the csv
        module does, floats at full (repr) precision.
    line_end : str
        Row terminator: the csv module's ``"\\r\\n"`` (RFC 4180), or ``"\\n"``.
    """
    buf = io.StringIO()
    w = csv.writer(buf, lineterminator=line_end)
    w.writerow(header)
    for r in rows:
        w.writerow(r if digits is None else [_cell(x, digits) for x in r])
    path = Path(path)
    with atomic_output(path) as tmp:
        with open(tmp, "w", newline="") as f:
            f.write(buf.getvalue())
    return path


def _cell(x, digits: int):
    if isinstance(x, float):
        return f"{x:.{digits}g}" if math.isfinite(x) else str(x)
    return x


def read_csv(path) -> list[dict]:
    """The rows of a CSV file with a header line, as dicts of strings."""
    with open(path, newline="") as f:
        return list(csv.DictReader(f))


def write_text(path, text: str) -> Path:
    """Write ``text`` (markdown, an index) to ``path`` atomically; returns the path."""
    path = Path(path)
    with atomic_output(path) as tmp:
        Path(tmp).write_text(text)
    return path


def pyplot(study: str):
    """matplotlib.pyplot on the Agg backend; a :class:`PrtbakeError` naming the ``study`` extra without it.

    ``study`` is the study's name, for the message.  Call it before the work
    so that a missing extra costs nothing and writes nothing.
    """
    try:
        import matplotlib
    except ImportError as exc:
        raise PrtbakeError(f"study {study} needs matplotlib for its charts: pip install 'prtbake[study]'") from exc
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def save_figure(fig, path, dpi: int = 90) -> Path:
    """Save a figure as a full-colour PNG at ``dpi``, atomically; returns the path."""
    path = Path(path)
    with atomic_output(path) as tmp:
        fig.savefig(tmp, dpi=dpi, format="png")
    return path


def save_png(fig, path, dpi: int = 80) -> Path:
    """Save a figure as a 256-colour palette PNG, atomically (charts stay well under 150 KB)."""
    from PIL import Image

    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=dpi, facecolor="white")
    buf.seek(0)
    img = Image.open(buf).convert("RGB").quantize(colors=256, method=Image.Quantize.MEDIANCUT)
    with atomic_output(path, suffix=".png") as tmp:
        img.save(tmp, format="PNG", optimize=True)
    return Path(path)


def finish_figure(fig, path, title: str, rect=None) -> Path:
    """Title, tight layout, save as a small PNG (:func:`save_png`) and close the figure."""
    import matplotlib.pyplot as plt

    fig.suptitle(title, fontsize=9)
    fig.tight_layout(rect=rect)
    save_png(fig, path)
    plt.close(fig)
    return Path(path)


def fmt(x, digits: int = 3) -> str:
    """Compact number for the markdown: ``digits`` significant digits, "n/a" for None and non-finite."""
    if x is None or (isinstance(x, float) and not math.isfinite(x)):
        return "n/a"
    return f"{x:.{digits}g}"
