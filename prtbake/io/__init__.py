"""File input and output: atomic writes, and the one OpenEXR reader and writer.

* :mod:`prtbake.io.atomic` — :func:`atomic_output`, through which every
  writer in prtbake goes (no half-written file, nothing clobbered on failure);
* :mod:`prtbake.io.exr` — :func:`read_exr` and :func:`write_exr`, the only
  code that talks to the OpenEXR binding.  Images (:func:`prtbake.image.read_exr`,
  :func:`prtbake.image.write_exr`) and light probes
  (:func:`prtbake.lighting.read_probe`, :func:`prtbake.lighting.write_probe`)
  both go through them;
* :mod:`prtbake.io.npz` — :func:`write_npz`, the ``.npz`` writer of transfer
  files (floats stored, the rest deflated at zlib's fastest level);
* :mod:`prtbake.io.obj` — :func:`~prtbake.io.obj.read_plain_obj`, the
  whole-file reader of OBJs of only ``v`` and triangle ``f`` records that
  :func:`prtbake.mesh.load_mesh` tries before trimesh.
"""

from .atomic import atomic_output, write_bytes_atomic
from .exr import ExrImage, read_exr, rgb_from_channels, write_exr
from .npz import write_npz

__all__ = ["atomic_output", "write_bytes_atomic", "ExrImage", "read_exr", "write_exr", "rgb_from_channels", "write_npz"]
