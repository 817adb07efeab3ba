"""Report: content, escaping, formatting, atomic directory writes."""

import io
import json

import numpy as np
import pytest
from PIL import Image

import femtools
from femtools.errors import InputError
from femtools.reporting import report as report_mod
from femtools.reporting.report import Report, format_value


def png(w=8, h=6, color=(200, 30, 30)):
    buf = io.BytesIO()
    Image.new("RGB", (w, h), color).save(buf, format="PNG")
    return buf.getvalue()


def sample():
    r = Report("QA <of> & stuff")
    r.add_heading("Counts")
    r.add_paragraph("first <b>para</b>\n\nsecond para")
    r.add_table(
        [{"name": "<script>x</script>", "v": np.float64(3.14159), "n": np.int64(11510)},
         {"name": "b", "v": 1e-7, "flag": True}],
        caption="Table & caption",
    )
    r.add_image("fig.png", png(), caption="a <red> box")
    r.add_json("stats", {"a": np.arange(3), "b": np.float32(1.5)})
    return r


def test_write_layout_and_content(tmp_path):
    out = sample().write(tmp_path / "rep")
    assert out == tmp_path / "rep" / "index.html"
    assert (tmp_path / "rep/figures/fig.png").read_bytes() == png()
    assert json.loads((tmp_path / "rep/stats.json").read_text()) == {"a": [0, 1, 2], "b": 1.5}
    rj = json.loads((tmp_path / "rep/report.json").read_text())
    assert rj["title"] == "QA <of> & stuff" and rj["femtools_version"] == femtools.__version__
    kinds = [b["type"] for b in rj["blocks"]]
    assert kinds == ["heading", "paragraph", "table", "image", "json"]
    table = rj["blocks"][2]
    assert table["columns"] == ["name", "v", "n", "flag"] and table["rows"][0]["n"] == 11510
    img = rj["blocks"][3]
    assert (img["file"], img["width"], img["height"]) == ("figures/fig.png", 8, 6)


def test_html_escapes_and_formats(tmp_path):
    page = sample().write(tmp_path / "rep").read_text()
    assert "<script>" not in page and "&lt;script&gt;" in page
    assert "<b>para</b>" not in page and "&lt;b&gt;para&lt;/b&gt;" in page
    assert "<title>QA &lt;of&gt; &amp; stuff</title>" in page
    assert "<p>second para</p>" in page
    assert '<td class="num">3.142</td>' in page
    assert '<td class="num">11\u2009510</td>' in page
    assert "1.000e-07" in page and "<td>yes</td>" in page
    assert "<figcaption>a &lt;red&gt; box</figcaption>" in page
    assert 'src="figures/fig.png"' in page and 'href="stats.json"' in page
    assert f"femtools {femtools.__version__}" in page and "UTC" in page
    assert "<style>" in page and "<link" not in page  # self-contained styling


@pytest.mark.parametrize(
    "value, text",
    [(None, "\u2014"), (float("nan"), "\u2014"), (0.0, "0"), (12.3456, "12.35"), (1234.5678, "1235"),
     (0.01234, "0.01234"), (2.5e6, "2.500e+06"), (-0.5, "-0.5000"), (7, "7"),
     (np.int32(1234567), "1\u2009234\u2009567"),
     (False, "no"), ((1.5, 2), "1.500, 2"), ("txt", "txt"), (float("inf"), "\u221e")],
)
def test_format_value(value, text):
    assert format_value(value) == text


def test_bad_inputs_rejected():
    r = Report("t")
    with pytest.raises(InputError, match="not a PNG"):
        r.add_image("x", b"GIF89a....................")
    for bad in ("../evil", "a/b", "", ".hidden"):
        with pytest.raises(InputError, match="invalid"):
            r.add_image(bad, png())
    r.add_image("one", png())
    with pytest.raises(InputError, match="already"):
        r.add_image("one.png", png())
    with pytest.raises(InputError, match="reserved"):
        r.add_json("report", {})
    with pytest.raises(InputError, match="not JSON"):
        r.add_json("obj", {"x": object()})
    with pytest.raises(InputError, match="level"):
        r.add_heading("h", level=1)
    with pytest.raises(InputError, match="row 0"):
        r.add_table([("a", 1)])


def test_rewrite_replaces_earlier_report(tmp_path):
    d = tmp_path / "rep"
    sample().write(d)
    r2 = Report("second")
    r2.add_paragraph("only text")
    r2.write(d)
    assert "second" in (d / "index.html").read_text()
    assert not (d / "figures").exists() and not (d / "stats.json").exists()
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]  # no temp directories left behind


def test_failed_write_leaves_earlier_report_intact(tmp_path, monkeypatch):
    d = tmp_path / "rep"
    sample().write(d)
    before = {p.name: p.read_bytes() for p in d.rglob("*") if p.is_file()}

    def boom(*a, **k):
        raise OSError("disk full")

    monkeypatch.setattr(report_mod, "write_text", boom)
    r2 = Report("new")
    r2.add_image("other", png(4, 4))
    with pytest.raises(OSError, match="disk full"):
        r2.write(d)
    after = {p.name: p.read_bytes() for p in d.rglob("*") if p.is_file()}
    assert after == before
    assert [p.name for p in tmp_path.iterdir()] == ["rep"]


def test_refuses_to_replace_unrelated_directory(tmp_path):
    d = tmp_path / "data"
    d.mkdir()
    (d / "precious.bs").write_bytes(b"123")
    with pytest.raises(InputError, match="not a femtools report"):
        Report("t").write(d)
    assert (d / "precious.bs").read_bytes() == b"123"
    f = tmp_path / "file"
    f.write_text("x")
    with pytest.raises(InputError, match="not a directory"):
        Report("t").write(f)
    empty = tmp_path / "empty"
    empty.mkdir()
    assert Report("t").write(empty).is_file()


def test_toc_and_key_values(tmp_path):
    r = Report("t")
    for h in ("A", "B", "C"):
        r.add_heading(h)
    r.add_key_values({"vertices": 3, "area": 0.5}, caption="kv")
    page = r.to_html()
    assert '<nav class="toc">' in page and page.count("<h2 ") == 3
    assert "<th>quantity</th><th>value</th>" in page


def test_links_are_escaped_and_relative(tmp_path):
    from femtools.errors import InputError
    from femtools.reporting.report import Report

    r = Report("links")
    r.add_link("model <report>", "../model/qa/index.html")
    html_text = r.to_html()
    assert '<a href="../model/qa/index.html">model &lt;report&gt;</a>' in html_text
    with pytest.raises(InputError):
        r.add_link("evil", "javascript:alert(1)")
    with pytest.raises(InputError):
        r.add_link("remote", "https://example.org/x")
