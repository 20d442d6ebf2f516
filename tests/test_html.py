"""The HTML report: parses, embeds every figure, holds every table, needs no network;
`cddopt report --html/--figures` through the CLI."""

from __future__ import annotations

import base64
import re
import sys
from html.parser import HTMLParser

import _smoke_report
import pytest
from typer.testing import CliRunner

from cddopt.cli import app
from cddopt.study.html import recommendation, render_html
from cddopt.study.report import build_tables, format_cell


class _Page(HTMLParser):
    """Elements by id, every attribute value, the text of every table's cells."""

    def __init__(self):
        super().__init__(convert_charrefs=True)
        self.ids: dict[str, str] = {}
        self.attrs: list[tuple[str, str, str]] = []
        self.order: list[str] = []
        self.tables: dict[str, list[list[str]]] = {}
        self.imgs: list[dict[str, str]] = []
        self.tags: set[str] = set()
        self._table = None
        self._cell: list[str] | None = None
        self._stack: list[str] = []

    def handle_starttag(self, tag, attrs):
        a = dict(attrs)
        self.tags.add(tag)
        self.attrs += [(tag, k, v or "") for k, v in attrs]
        if "id" in a:
            self.ids[a["id"]] = tag
            self.order.append(a["id"])
        if tag == "img":
            self.imgs.append(a)
        if tag == "table":
            self._table = a.get("id")
            self.tables[self._table] = []
        elif tag == "tr" and self._table:
            self.tables[self._table].append([])
        elif tag in ("td", "th") and self._table:
            self._cell = []

    def handle_endtag(self, tag):
        if tag in ("td", "th") and self._cell is not None:
            self.tables[self._table][-1].append("".join(self._cell))
            self._cell = None
        elif tag == "table":
            self._table = None

    def handle_data(self, data):
        if self._cell is not None:
            self._cell.append(data)


@pytest.fixture(scope="module")
def page():
    results = _smoke_report.smoke_results()
    tables = build_tables(results)
    figs = _smoke_report.smoke_figures()
    text = render_html(results, tables, figs, _smoke_report.smoke_pngs())
    p = _Page()
    p.feed(text)
    p.close()
    return text, p, tables, figs, results


def test_page_embeds_every_figure_as_png(page):
    _, p, _, figs, _ = page
    assert figs
    for f in figs:
        assert p.ids.get(f"fig-{f.name}") == "figure", f.name
    srcs = [img["src"] for img in p.imgs]
    assert len(srcs) == len(figs)
    for src, (name, png) in zip(srcs, _smoke_report.smoke_pngs().items(), strict=True):
        head = "data:image/png;base64,"
        assert src.startswith(head), name
        assert base64.b64decode(src[len(head):]) == png
    assert all(img.get("alt") for img in p.imgs)


def test_page_holds_every_table_cell_for_cell(page):
    _, p, tables, _, _ = page
    shown = [n for n, rows in tables.items() if rows]
    # (the failures table is shown only when a job failed; the smoke run has none)
    assert {"table1", "table2", "table3", "table4", "tradeoff"} <= set(shown)
    for name in shown:
        rows = tables[name]
        html_rows = p.tables[f"table-{name}"]
        cols = [c for c in dict.fromkeys(k for r in rows for k in r)
                if c != "message" or name == "failures"]
        assert html_rows[0] == cols
        assert html_rows[1:] == [[format_cell(r.get(c), c) for c in cols] for r in rows]


def test_page_needs_no_network(page):
    text, p, _, _, _ = page
    plain = re.sub(r"data:image/png;base64,[A-Za-z0-9+/=]+", "data:", text)
    assert "http:" not in plain and "https:" not in plain and "file:" not in plain
    assert "//" not in plain  # no protocol-relative URLs either
    for tag, attr, value in p.attrs:
        if attr in ("src", "href", "srcset", "action", "data", "poster"):
            assert value.startswith(("data:", "#")), (tag, attr, value[:60])
    assert not p.tags & {"link", "iframe", "object", "embed", "base"}  # one inline script
    assert "url(" not in text and "@import" not in text


def test_page_order_summary_first_then_tables_figures_study_provenance(page):
    text, p, _, figs, results = page
    order = p.order
    want = ["summary", "fig-tradeoff", "table-tradeoff", "tables", "table-table1", "models",
            f"fig-{figs[1].name}", "responses", "gains", "study", "provenance",
            "provenance-packages", "provenance-keys"]
    idx = [order.index(k) for k in want]
    assert idx == sorted(idx)
    meta = results["meta"]
    assert "name: smoke" in text and "configs" not in meta["study_file"][:0]
    for line in meta["study_file"].splitlines()[:5]:
        assert line.replace("'", "&#x27;").replace('"', "&quot;").replace(
            "<", "&lt;").replace(">", "&gt;") in text
    assert meta["created_utc"] in text
    keys = p.tables["provenance-keys"]
    assert any(row[1] == results["models"]["r0.012"]["keys"]["fit"] for row in keys)
    assert any(row[0] == "numpy" for row in p.tables["provenance-packages"])


def test_summary_names_the_design_to_pick():
    def row(r, ctrl, tv1, tv2, verdict, status="ok"):
        return {"radius [m]": r, "controller": ctrl, "TV1": tv1, "TV2": tv2, "status": status,
                "verdict": verdict, "meets": verdict.startswith("meets")}

    rows = [
        row(0.012, "LTI PID", 1.5, 2.6, "TV2 = 2.6 > 2"),
        row(0.016, "optimised LPV PID", 1.4, 1.8, "meets TV2 ≤ 2"),
        row(0.02, "LTI PID", 1.2, 1.7, "meets TV2 ≤ 2"),
        row(0.01, "LTI PID", float("inf"), float("inf"), "unstable"),
        # the best TV2 of all, and an axis that never reaches its moves: never picked
        row(0.01, "optimised LPV PID", 0.3, 0.3,
            "no position loop (rigid-body P frequency 0 Hz < 0.5 Hz)"),
    ]
    rec = recommendation({"tradeoff": rows})
    assert [r["radius [m]"] for r in rec["meets"]] == [0.02, 0.016]
    assert [r["radius [m]"] for r in rec["unstable"]] == [0.01]
    assert [r["controller"] for r in rec["rejected"]] == ["optimised LPV PID"]
    from cddopt.study.html import _verdict

    v = _verdict({"tradeoff": rows})
    assert "2 of 5 designs meet" in v and "r = 20 mm</b> with the <b>LTI PID" in v
    assert "Lightest beam that meets the verdict: <b>r = 16 mm" in v
    assert "Rejected (a machine could not run them): 10 mm optimised LPV PID (no position" in v
    none = _verdict({"tradeoff": rows[:1]})
    assert "No design meets" in none and "r = 12 mm" in none
    only_bad = _verdict({"tradeoff": rows[-1:]})
    assert "No design of this run is one a machine could run" in only_bad


def test_cli_report_html_and_figures(tmp_path, monkeypatch):
    from cddopt.study import figures as fg

    # the figures themselves are tested in test_figures.py: reuse the rendered ones
    # (rendered before build_figures is replaced, or the cache would call the stand-in)
    figs = _smoke_report.smoke_figures()
    _smoke_report.smoke_pngs(), _smoke_report.smoke_svgs()
    monkeypatch.setattr(fg, "build_figures", lambda results, **kw: list(figs))
    monkeypatch.setattr(fg, "figure_bytes", _smoke_report.cached_figure_bytes)
    run_dir = _smoke_report.smoke_run_dir()
    runner = CliRunner()
    res = runner.invoke(app, ["report", str(run_dir), "--html-path", str(tmp_path / "r.html"),
                              "--figures", str(tmp_path / "figs")])
    assert res.exit_code == 0, res.output
    written = res.stdout.split()
    names = {f.name for f in _smoke_report.smoke_figures()}
    assert sorted(written[:-1]) == sorted(str(tmp_path / "figs" / f"{n}.{x}")
                                          for n in names for x in ("png", "svg"))
    assert written[-1] == str(tmp_path / "r.html")
    # the files of the CLI are the figures of the library (deterministic)
    for n, png in _smoke_report.smoke_pngs().items():
        assert (tmp_path / "figs" / f"{n}.png").read_bytes() == png
    assert (tmp_path / "r.html").read_text().startswith("<!DOCTYPE html>")


def test_cli_report_without_matplotlib_is_one_line(monkeypatch, tmp_path):
    monkeypatch.setitem(sys.modules, "cddopt.study.figures", None)  # import → ImportError
    res = CliRunner().invoke(app, ["report", str(_smoke_report.smoke_run_dir()), "--html-path",
                                   str(tmp_path / "x.html")])
    assert res.exit_code == 2
    err = res.stderr.strip()
    assert err.startswith("error: --html and --figures need matplotlib") and "\n" not in err
    assert not (tmp_path / "x.html").exists()
