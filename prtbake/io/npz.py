"""Writing ``.npz`` archives that :func:`numpy.load` reads, compressing only what compresses cheaply.

:func:`numpy.savez_compressed` deflates every member at zlib's default
level.  A transfer file's float arrays (the SH coefficients, positions,
normals) are close to incompressible bit patterns: deflating them takes
most of the write time and saves little, while its integer arrays (faces,
per-vertex node and index ids) and the JSON meta shrink several times at
zlib's fastest level.  :func:`write_npz` stores the floats as they are and
deflates the rest at level 1 (measured on the 35k-vertex bunny's 4-band bake:
4.8 MB in 1/10 of ``savez_compressed``'s time, against its 3.8 MB;
docs/baking.md).  Every member is a plain ``.npy`` in a zip archive, as
numpy writes it, so old and new files load the same way.
"""

from __future__ import annotations

import io
import zipfile

import numpy as np

__all__ = ["write_npz"]

#: zlib level for the members that are deflated (integers, booleans, strings)
DEFLATE_LEVEL = 1


def _npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.lib.format.write_array(buf, a, allow_pickle=False)
    return buf.getvalue()


def write_npz(fh, arrays: dict) -> None:
    """Write ``arrays`` (name → array) to the binary file ``fh`` as an ``.npz``.

    Float and complex arrays are stored; integer, boolean and string arrays
    are deflated at :data:`DEFLATE_LEVEL`.  Members carry a fixed timestamp,
    so equal arrays give equal bytes.  Object arrays are refused (``numpy.load``
    would need pickle to read them).
    """
    with zipfile.ZipFile(fh, "w", allowZip64=True) as zf:
        for name, value in arrays.items():
            a = np.asanyarray(value)
            if a.dtype.hasobject:
                raise TypeError(f"{name}: object arrays cannot be written without pickle")
            info = zipfile.ZipInfo(f"{name}.npy", date_time=(1980, 1, 1, 0, 0, 0))
            info.external_attr = 0o600 << 16
            if a.dtype.kind in "fc":
                info.compress_type = zipfile.ZIP_STORED
                with zf.open(info, "w", force_zip64=True) as out:
                    np.lib.format.write_array(out, a, allow_pickle=False)
            else:
                zf.writestr(info, _npy_bytes(a), compress_type=zipfile.ZIP_DEFLATED, compresslevel=DEFLATE_LEVEL)
