"""``prtbake bench sh`` runs end to end on a small case and rejects bad flags."""

import re

import pytest

from prtbake.cli import main


def test_bench_sh_runs_and_compares_the_same_function(capsys):
    pytest.importorskip("sphericart")
    assert main(["bench", "sh", "--points", "3000", "--bands", "2,4", "--repeats", "5"]) == 0
    out = capsys.readouterr().out
    rows = [line.split() for line in out.splitlines() if re.match(r"float(32|64)\s", line)]
    assert len(rows) == 4  # 2 dtypes × 2 band counts
    # eval_sh's paths side by side: the compiled kernel (where numba is installed) and the numpy path
    paths = 2 if "compiled ns/pt" in out else 1
    for row in rows:
        assert len(row) == 3 + 2 * paths + 2
        dtype, ours, peer, ratios, diff = row[0], row[3:3 + paths], row[3 + paths], row[4 + paths:-1], row[-1]
        assert min(map(float, ours)) > 0 and float(peer) > 0 and min(map(float, ratios)) > 0
        # sphericart and eval_sh agree: the same convention, not just the same shape
        assert float(diff) <= (1e-13 if dtype == "float64" else 1e-5)
    assert "target <= 1" in out and ("compiled worst" in out) == (paths == 2)


@pytest.mark.parametrize("argv, flag", [
    (["--bands", "0"], "--bands"),
    (["--bands", "3,x"], "--bands"),
    (["--points", "0"], "--points"),
    (["--repeats", "3"], "--repeats"),
])
def test_bench_sh_bad_flags(capsys, argv, flag):
    assert main(["bench", "sh", *argv]) == 2
    assert flag in capsys.readouterr().err
