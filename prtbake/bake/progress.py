"""Progress of a bake: a tqdm bar on stderr (vertices on threads, chunks on Dask) or a callback in chunks."""

from __future__ import annotations

import sys

__all__ = ["Progress"]


class _NoBar:
    def update(self, n):
        pass

    def close(self):
        pass

    def set_description(self, s):
        pass


def _progress_bar(enabled: bool, total: int, desc: str, unit: str = "vtx"):
    if not enabled:
        return _NoBar()
    from tqdm import tqdm

    return tqdm(total=total, desc=desc, unit=unit, file=sys.stderr, leave=False, dynamic_ncols=True)


class Progress:
    """Counts finished chunks; feeds the bar and the ``progress`` callback."""

    def __init__(self, progress, total_chunks: int, total_vertices: int, by_chunk: bool):
        self.total, self.done = total_chunks, 0
        self.callback = progress if callable(progress) else None
        self.by_chunk = by_chunk
        enabled = bool(progress) and self.callback is None
        self.bar = _progress_bar(enabled, total_chunks if by_chunk else total_vertices, "bake",
                                 "chunk" if by_chunk else "vtx")

    def chunk_done(self, kind: str, n_vertices: int) -> None:
        """Count one finished chunk of ``n_vertices`` (the vertex bar leaves out the pilot: pass 2 counts them)."""
        self.done += 1
        if self.by_chunk:
            self.bar.update(1)
        elif kind != "pilot":
            self.bar.update(n_vertices)
        if self.callback is not None:
            self.callback(self.done, self.total)

    def close(self):
        """Close the bar."""
        self.bar.close()
