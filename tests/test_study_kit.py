"""prtbake.study.kit: the studies' shared writers and inputs."""

import sys

import pytest

from prtbake.errors import PrtbakeError
from prtbake.study import kit


def test_write_csv_formats_as_each_study_needs(tmp_path):
    rows = [[1, 0.123456789, float("nan"), "a"], [2, -float("inf"), 1e-20, ""]]
    p = kit.write_csv(tmp_path / "a.csv", ["i", "x", "y", "s"], rows)
    assert p.read_bytes() == b"i,x,y,s\r\n1,0.123457,nan,a\r\n2,-inf,1e-20,\r\n"
    kit.write_csv(tmp_path / "b.csv", ["i", "x"], [[1, 0.123456789]], digits=None, line_end="\n")
    assert (tmp_path / "b.csv").read_bytes() == b"i,x\n1,0.123456789\n"
    assert kit.read_csv(tmp_path / "a.csv")[1] == {"i": "2", "x": "-inf", "y": "1e-20", "s": ""}


def test_a_failed_write_leaves_the_old_file_and_no_temporary(tmp_path):
    p = tmp_path / "out.csv"
    p.write_text("old\n")

    def rows():
        yield [1]
        raise RuntimeError("the study failed half-way")

    with pytest.raises(RuntimeError):
        kit.write_csv(p, ["x"], rows())
    assert p.read_text() == "old\n"
    assert sorted(x.name for x in tmp_path.iterdir()) == ["out.csv"]


def test_pyplot_without_matplotlib_names_the_extra(monkeypatch):
    monkeypatch.setitem(sys.modules, "matplotlib", None)  # import matplotlib → ImportError
    with pytest.raises(PrtbakeError, match=r"^study grazing needs matplotlib for its charts: pip install 'prtbake\[study\]'$"):
        kit.pyplot("grazing")


def test_data_dir_follows_the_environment(monkeypatch, tmp_path):
    monkeypatch.setenv("PRTBAKE_DATA", str(tmp_path))
    assert kit.data_dir() == tmp_path
    monkeypatch.delenv("PRTBAKE_DATA")
    assert kit.data_dir().parts[-2:] == ("shared", "data")


def test_a_chart_that_fails_while_saving_leaves_nothing(tmp_path):
    class Broken:
        def savefig(self, path, **kw):
            with open(path, "wb") as f:
                f.write(b"\x89PNG half")
            raise OSError("disk full")

    p = tmp_path / "chart.png"
    with pytest.raises(OSError, match="disk full"):
        kit.save_figure(Broken(), p)
    assert list(tmp_path.iterdir()) == []
