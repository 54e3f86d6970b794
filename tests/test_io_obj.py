"""The whole-file plain-OBJ reader gives what the line-by-line reader gives, array for array or refusal for refusal."""

import os
from pathlib import Path

import numpy as np
import pytest

from prtbake.io.obj import NOT_PLAIN, UNKNOWN, read_plain_obj
from prtbake.mesh import _plain_obj_lines

DATA = Path(os.environ.get("PRTBAKE_DATA", Path(__file__).resolve().parents[1].parent / "shared" / "data")) / "meshes"

_TET = "v 0 0 0\nv 1 0 0\nv 0.5 -2.5e-3 7\nv 0 0 1\nf 1 2 3\nf 1 3 4\n"

CASES = {
    "plain": _TET,
    "no final newline": _TET.rstrip("\n"),
    "comments and blank lines": "# head\n\n" + _TET.replace("f 1 2 3", "  # inside\n   \nf 1 2 3") + "#tail",
    "interleaved v and f": "v 0 0 0\nv 1 0 0\nv 0 1 0\nf 1 2 3\nv 0 0 1\nf 1 2 4\n",
    "extra spaces": "v  0   0 0  \nv 1 0 0\nv 0 1 0\nf  1 2   3 \n",
    "three numbers a record in total only": "v 0 0\nv 0 1 0 0\nv 0 1 0\nf 1 2 3\n",
    "exponents, signs, nan": "v -0 +1 1e-300\nv nan 1 2\nv 0 1 0\nf 1 2 3\n",
    "no faces": "v 0 0 0\nv 1 0 0\n",
    "faces without vertices": "f 1 2 3\n",
    "texture coordinates": _TET + "vt 0 0\n",
    "a quad": _TET + "f 1 2 3 4\n",
    "slashes": _TET + "f 1/1 2/2 3/3\n",
    "a group": "g part\n" + _TET,
    "indented record": " " + _TET,
    "a v with colours": _TET + "v 1 2 3 0.5 0.5 0.5\n",
    "a word for a number": _TET + "v 1 x 3\n",
    "a fused number": _TET + "v 1-2 3 4\n",
    "a record letter alone": _TET + "v\n",
    "only comments": "# nothing\n",
    "empty": "",
}


def _same(a, b):
    if isinstance(a, str) or isinstance(b, str):
        return a == b
    return all(x.dtype == y.dtype and x.shape == y.shape and x.tobytes() == y.tobytes() for x, y in zip(a, b))


@pytest.mark.parametrize("name", sorted(CASES))
def test_whole_file_reader_matches_the_line_reader(name):
    text = CASES[name]
    assert _same(read_plain_obj(text.encode("ascii")), _plain_obj_lines(text)), name


def test_other_bytes_go_to_the_line_reader():
    for text in (_TET.replace("\n", "\r\n"), _TET + "# caf\u00e9\n", _TET.replace(" ", "\x0c", 1)):
        assert read_plain_obj(text.encode("utf-8")) is UNKNOWN
    assert read_plain_obj(b"v 0 0 0\nvn 0 0 1\n") is NOT_PLAIN


@pytest.mark.data
@pytest.mark.parametrize("mesh, plain", [("stanford-bunny.obj", True), ("teapot.obj", True),
                                         ("armadillo.obj", True), ("suzanne.obj", False)])
def test_real_meshes_read_bit_for_bit(mesh, plain):
    path = DATA / mesh
    if not path.exists():
        pytest.skip("shared data folder absent")
    text = path.read_bytes().decode("utf-8", errors="replace")
    fast, lines = read_plain_obj(text.encode("ascii")), _plain_obj_lines(text)
    assert _same(fast, lines)
    assert (fast is NOT_PLAIN) != plain  # suzanne.obj has normals and texture coordinates
    if plain:
        assert len(fast[0]) > 0 and np.isfinite(fast[0]).all()


def test_one_sort_gives_the_weld_of_the_used_records():
    """The plain-OBJ reader's weld ids (from the records' sort) are :func:`_weld_ids` of the kept vertices."""
    from prtbake.mesh import _record_groups, _weld_ids

    rng = np.random.default_rng(7)
    records = rng.integers(0, 4, size=(300, 3)).astype(np.float64)  # many equal rows
    records[::17] = -0.0  # -0.0 and 0.0 weld, as in the float compare
    used = rng.random(300) < 0.7
    first, weld = _record_groups(records, used)
    assert np.array_equal(weld, _weld_ids(records[used], np.zeros(int(used.sum()), dtype=np.int64)))
    assert np.array_equal(first, _record_groups(records, None)[0])
    assert all(np.array_equal(records[first[k]], records[k]) and first[k] <= k for k in range(300))
