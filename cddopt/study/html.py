"""One self-contained HTML page of a study run: summary, trade-off, tables, figures,
the study file and the provenance, in that order.

Self-contained: the figures are embedded as PNG data URIs, the style sheet is inline,
and the page references no URL (no fonts, scripts or images to fetch), so it opens
offline and can be mailed as one file.  Links inside the page are ``#anchors``.

The summary answers the question the study is run for — which beam and which
controller — from the trade-off rows of :func:`cddopt.study.report.build_tables`:
the designs meeting the paper's limit TV2 ≤ 2, or, if none does, the closest ones.
"""

from __future__ import annotations

import base64
import html
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

from cddopt.study.figures import StudyFigure, figure_bytes
from cddopt.study.report import _TITLES, credible_row, format_cell
from cddopt.study.rows import MEETS, MEETS_TEXT

__all__ = ["render_html", "recommendation"]

_CSS = """
body { font-family: "DejaVu Sans", Arial, Helvetica, sans-serif; margin: 0 auto;
       max-width: 1180px; padding: 0 24px 48px; color: #1b1b1b; line-height: 1.45; }
h1 { font-size: 1.6em; margin: 24px 0 4px; }
h2 { font-size: 1.3em; margin-top: 36px; border-bottom: 2px solid #0072B2;
     padding-bottom: 3px; }
h3 { font-size: 1.08em; margin-top: 26px; }
p.lead { color: #444; margin-top: 0; }
nav { font-size: 0.92em; margin: 10px 0 0; }
nav a { margin-right: 14px; color: #0072B2; }
.verdict { background: #f3f8fc; border-left: 5px solid #0072B2; padding: 10px 16px;
           margin: 14px 0; font-size: 1.02em; }
.verdict.none { background: #fdf3ee; border-left-color: #D55E00; }
table { border-collapse: collapse; margin: 8px 0 16px; font-size: 0.86em; }
caption { text-align: left; font-weight: bold; padding: 4px 0; }
th, td { border: 1px solid #c9c9c9; padding: 3px 8px; text-align: right; }
th { background: #eef1f4; }
td.text, th.text { text-align: left; }
tr.meets td { background: #e6f4ee; }
figure { margin: 18px 0 28px; }
figure img { max-width: 100%; height: auto; border: 1px solid #ddd; }
figcaption { font-size: 0.9em; color: #333; max-width: 980px; }
pre { background: #f6f6f6; border: 1px solid #ddd; padding: 10px; overflow-x: auto;
      font-size: 0.85em; }
.small { font-size: 0.85em; color: #555; }
th.sortable { cursor: pointer; }
th.sortable:after { content: " \\2195"; color: #888; font-size: 0.8em; }
"""

#: Click a column header to sort (numbers numerically, "—" last); inline, no resources.
_SORT_JS = r"""
document.querySelectorAll("table.sortable").forEach(function (t) {
  t.querySelectorAll("th").forEach(function (th, i) {
    th.classList.add("sortable");
    th.addEventListener("click", function () {
      var body = t.tBodies[0], rows = Array.prototype.slice.call(body.rows);
      var asc = th.getAttribute("data-dir") !== "asc";
      th.setAttribute("data-dir", asc ? "asc" : "desc");
      function key(r) {
        var s = r.cells[i].textContent.trim(), v = parseFloat(s);
        return s === "inf" ? Infinity : (isNaN(v) ? s : v);
      }
      rows.sort(function (a, b) {
        var x = key(a), y = key(b);
        if (typeof x === typeof y) { return (x < y ? -1 : x > y ? 1 : 0) * (asc ? 1 : -1); }
        return typeof x === "number" ? -1 : 1;
      });
      rows.forEach(function (r) { body.appendChild(r); });
    });
  });
});
document.querySelectorAll("input.filter").forEach(function (box) {
  box.addEventListener("input", function () {
    var words = box.value.toLowerCase().split(/\s+/).filter(Boolean);
    var t = document.getElementById(box.getAttribute("data-table"));
    Array.prototype.forEach.call(t.tBodies[0].rows, function (r) {
      var text = r.textContent.toLowerCase();
      r.style.display = words.every(function (w) { return text.indexOf(w) >= 0; }) ? "" : "none";
    });
  });
});
"""


def _e(x: Any) -> str:
    return html.escape(str(x), quote=True)


def _mm(r: float) -> str:
    return f"{r * 1e3:g} mm"


def _fmt_tv(x: Any) -> str:
    return "—" if x is None or not math.isfinite(float(x)) else f"{float(x):.3g}"


def recommendation(tables: Mapping[str, list[dict[str, Any]]]) -> dict[str, Any]:
    """The designs to pick, from the trade-off rows.

    Returns
    -------
    dict
        ``meets``: rows whose verdict meets TV2 ≤ 2 (:mod:`cddopt.verdict`: stable, a
        position loop, every move reached, force within the limit; best TV2 first);
        ``ranked``: every credible stable row (it fails at most the TV2 limit) by TV2,
        then TV1; ``unstable``: rows without a finite TV2; ``rejected``: stable rows a
        machine could not run (no position loop, a move not reached, too much force).
    """
    rows = tables.get("tradeoff", [])

    def finite(r):
        return r.get("TV2") is not None and math.isfinite(float(r["TV2"])) and \
            r.get("TV1") is not None and math.isfinite(float(r["TV1"]))

    ranked = sorted((r for r in rows if finite(r) and credible_row(r)),
                    key=lambda r: (r["TV2"], r["TV1"]))
    return {"meets": [r for r in ranked if r.get(MEETS)], "ranked": ranked,
            "unstable": [r for r in rows if not finite(r)],
            "rejected": [r for r in rows if finite(r) and not credible_row(r)]}


def _design(r: dict[str, Any]) -> str:
    note = "" if r.get("status") == "ok" else f" ({r.get('status')})"
    return (f"<b>r = {_e(_mm(r['radius [m]']))}</b> with the <b>{_e(r['controller'])}</b>"
            f"{_e(note)} (TV1 {_fmt_tv(r['TV1'])}, TV2 {_fmt_tv(r['TV2'])})")


def _verdict(tables) -> str:
    rec = recommendation(tables)
    out = []
    if not rec["ranked"]:
        why = "; ".join(f"{_mm(r['radius [m]'])} {r['controller']}: {r.get('verdict')}"
                        for r in rec["rejected"])
        return ('<div class="verdict none">No design of this run is one a machine could '
                "run" + (f" ({_e(why)})" if why else "; see the failures table") + ".</div>")
    if rec["meets"]:
        best = rec["meets"][0]
        lightest = min(rec["meets"], key=lambda r: (r["radius [m]"], r["TV2"]))
        out.append(f'<div class="verdict"><p><b>{len(rec["meets"])} of '
                   f'{len(tables["tradeoff"])} designs {_e(MEETS_TEXT)}.</b> '
                   f"Best gripper behaviour: {_design(best)}.")
        if lightest is not best:
            out.append(f" Lightest beam that meets the verdict: {_design(lightest)}.")
        out.append("</p>")
    else:
        best = rec["ranked"][0]
        out.append(f'<div class="verdict none"><p><b>No design meets the verdict</b> '
                   f"({len(tables['tradeoff'])} designs; {_e(MEETS_TEXT[5:])}). Closest: "
                   f"{_design(best)}. None of the designs is acceptable.")
        out.append("</p>")
    best_tv1 = min(rec["ranked"], key=lambda r: (r["TV1"], r["TV2"]))
    if best_tv1 is not best:
        out.append(f"<p>Trade-off: the smoothest motor (lowest TV1) is {_design(best_tv1)}.</p>")
    per_radius: dict[float, dict[str, Any]] = {}
    for r in rec["ranked"]:
        per_radius.setdefault(r["radius [m]"], r)
    out.append("<p>Best controller per beam: " + "; ".join(
        f"{_e(_mm(rad))}: {_e(r['controller'])}, TV2 {_fmt_tv(r['TV2'])}"
        for rad, r in sorted(per_radius.items())) + ".</p>")
    if rec["rejected"]:
        out.append("<p>Rejected (a machine could not run them): " + "; ".join(
            f"{_e(_mm(r['radius [m]']))} {_e(r['controller'])} ({_e(r.get('verdict'))})"
            for r in rec["rejected"]) + ".</p>")
    if rec["unstable"]:
        out.append("<p>Without a result (unstable or failed): " + "; ".join(
            f"{_e(_mm(r['radius [m]']))} {_e(r['controller'])} ({_e(r.get('status'))})"
            for r in rec["unstable"]) + ".</p>")
    out.append('<p class="small">TV1, TV2: total variation of the encoder and of the gripper '
               "divided by that of the reference (ideal 1, lower is better), on the "
               "varying-length pulse train. TV2 ≤ 2 corresponds to M<sub>T</sub> &lt; 2, i.e. "
               "GM ≥ 1.5 and PM ≥ 29°.</p></div>")
    return "".join(out)


def design_recommendation(rows: list[dict[str, Any]]) -> str:
    """One sentence: the design to pick on one trajectory and why.

    Among the designs that meet the verdict on every plant variation (else on the
    nominal plant), the one whose worst move settles first (the tables' ``settle worst``,
    :data:`cddopt.study.design_space.SETTLE`), then the lighter beam; when none of them
    settles every move, the one with the fewest moves that never settle, then the
    lowest TV2.  With none that meets: the closest, and what it fails.
    """
    from cddopt.study.design_space import SETTLE
    from cddopt.study.rows import SETTLE_COLUMNS

    def settle(r) -> float:
        t = r.get(SETTLE)
        return t if t is not None and math.isfinite(t) else math.inf

    def never(r) -> int:  # "k of n" moves never settled (0 for a run without the column)
        v = r.get(SETTLE_COLUMNS[2])
        return int(str(v).split()[0]) if v else 0

    def key(r):
        return (settle(r), never(r), r["TV2"], r["beam mass [kg]"])

    def facts(r) -> str:
        t = settle(r)
        bits = [f"its worst move settles in {t:.3g} s" if math.isfinite(t) else
                f"{r.get(SETTLE_COLUMNS[2])} moves never settle"
                if r.get(SETTLE_COLUMNS[2]) else None,
                f"TV2 {_fmt_tv(r['TV2'])}", f"{r['beam mass [kg]']:.2f} kg beam",
                f"{r['RMS force [N]']:.3g} N RMS force" if r.get("RMS force [N]") else None]
        return ", ".join(b for b in bits if b)

    robust = [r for r in rows if r.get("meets on every plant")]
    nominal = [r for r in rows if r.get(MEETS)]
    pick = robust or nominal
    if pick:
        best = min(pick, key=key)
        where = "on every plant variation" if robust else "on the nominal plant only"
        why = ("its worst move settles first" if math.isfinite(settle(best)) else
               "none settles every move; it leaves the fewest unsettled, then has the "
               "lowest TV2")
        return (f"{_mm(best['radius [m]'])} with the {best['controller']}: of the "
                f"{len(pick)} design(s) that meet the verdict {where}, {why} "
                f"({facts(best)}).")
    stable = [r for r in rows if r.get("TV2") is not None and math.isfinite(r["TV2"])]
    if not stable:
        return "no design of this trajectory is stable."
    near = min(stable, key=lambda r: (not r.get("credible"), r["TV2"]))
    return (f"none: no design meets the verdict; the closest is {_mm(near['radius [m]'])} "
            f"with the {near['controller']} ({facts(near)}); its verdict: "
            f"{near['verdict']}.")


def _design_verdict(tables) -> str:
    """Per trajectory: one recommendation, with its reason, in one sentence."""
    items = []
    rows = tables["design_space"]
    for traj in dict.fromkeys(r["trajectory"] for r in rows):
        text = design_recommendation([r for r in rows if r["trajectory"] == traj])
        items.append(f"<li><b>{_e(traj)}</b>: {_e(text)}</li>")
    return ('<div class="verdict"><p>Recommended design per trajectory:</p><ul>'
            + "".join(items) + "</ul></div>")


def _table(name: str, rows: list[dict[str, Any]]) -> str:
    cols = [c for c in dict.fromkeys(k for r in rows for k in r)
            if c != "message" or name == "failures"]
    head = "".join(f'<th class="{"text" if c in ("controller", "status", "job", "reason") else ""}'
                   f'">{_e(c)}</th>' for c in cols)
    body = []
    for r in rows:
        cls = ' class="meets"' if r.get(MEETS) else ""
        cells = "".join(
            f'<td class="{"text" if isinstance(r.get(c), str) else ""}">'
            + (f'<a href="#design-{_e(r[c])}">{_e(r[c])}</a>' if name == "design_space"
               and c == "job" else _e(format_cell(r.get(c), c))) + "</td>" for c in cols)
        body.append(f"<tr{cls}>{cells}</tr>")
    search = (f'<input class="filter" data-table="table-{_e(name)}" size="60" placeholder='
              '"filter rows: every word must appear, e.g. pulses optimised yes">'
              if len(rows) > 8 else "")
    return (f'{search}<table id="table-{_e(name)}" class="sortable"><caption>'
            f"{_e(_TITLES[name])}</caption>"
            f"<thead><tr>{head}</tr></thead><tbody>{''.join(body)}</tbody></table>")


def _figure(fig: StudyFigure, png: bytes, number: int) -> str:
    data = base64.b64encode(png).decode("ascii")
    return (f'<figure id="fig-{_e(fig.name)}"><img src="data:image/png;base64,{data}" '
            f'alt="{_e(fig.title)}"><figcaption><b>Figure {number}. {_e(fig.title)}.</b> '
            f'{_e(fig.caption)} <span class="small">Files: {_e(fig.name)}.png, '
            f"{_e(fig.name)}.svg</span></figcaption></figure>")


def _kv_table(tid: str, caption: str, rows: Sequence[tuple[str, str]]) -> str:
    body = "".join(f'<tr><td class="text">{_e(k)}</td><td class="text">{_e(v)}</td></tr>'
                   for k, v in rows)
    return (f'<table id="{_e(tid)}"><caption>{_e(caption)}</caption>'
            f"<tbody>{body}</tbody></table>")


def render_html(results: dict[str, Any], tables: Mapping[str, list[dict[str, Any]]],
                figures: Sequence[StudyFigure],
                images: Mapping[str, bytes] | None = None,
                extra: Sequence[str] = ()) -> str:
    """The report page.

    Parameters
    ----------
    results : dict
        :func:`cddopt.study.results.read_results` of the run.
    tables : dict
        :func:`cddopt.study.report.build_tables` of the same run.
    figures : sequence of StudyFigure
        :func:`cddopt.study.figures.build_figures` of the same run.
    images : mapping, optional
        PNG bytes by figure name (rendered here when missing).
    extra : sequence of str
        HTML sections placed after the tables and figures (the co-design's,
        :func:`cddopt.study.codesign_report.report_html`).

    Returns
    -------
    str
        The whole page (UTF-8 text).
    """
    meta = results["meta"]
    study = json.loads(meta["study_json"])
    fig_html = _FigureHTML(images)
    parts = _head(results, tables, study)
    parts += _summary(tables, figures, fig_html)
    parts += _tables_and_figures(tables, figures, fig_html)
    parts += list(extra)
    parts += _drill_down(results, tables, study)
    parts += _provenance(meta, study)
    parts.append(f"<script>{_SORT_JS}</script>")
    parts.append("</body></html>")
    return "\n".join(parts) + "\n"


#: Points per curve of a drill-down sketch (the response decimated to them: enough to
#: see a move, its overshoot and its settling on a 480 px wide sketch).
SKETCH_POINTS = 400


def _polyline(t, y, box: tuple[float, float, float, float], lim: tuple[float, float],
              color: str, dash: str = "") -> str:
    """``y(t)`` as an SVG polyline in ``box`` = (x0, y0, width, height), y over ``lim``."""
    import numpy as np

    t, y = np.asarray(t, float), np.asarray(y, float)
    k = max(1, t.size // SKETCH_POINTS)
    t, y = t[::k], y[::k]
    x0, y0, w, h = box
    lo, hi = lim
    span = (hi - lo) or 1.0
    xs = x0 + w * (t - t[0]) / ((t[-1] - t[0]) or 1.0)
    ys = y0 + h * (1 - (np.clip(y, lo, hi) - lo) / span)
    pts = " ".join(f"{a:.1f},{b:.1f}" for a, b in zip(xs, ys, strict=True))
    extra = f' stroke-dasharray="{dash}"' if dash else ""
    return (f'<polyline fill="none" stroke="{color}" stroke-width="1"{extra} '
            f'points="{pts}"/>')


def design_sketch(rsp: Mapping[str, Any], fmax: float | None) -> str:
    """A design's response as one inline SVG: gripper x_g and reference r above, the
    motor force F_m with ±F_max beneath (no image files, no script)."""
    import numpy as np

    t = np.asarray(rsp["t"], float)
    pos = np.concatenate([np.asarray(rsp["r"], float), np.asarray(rsp["x_g"], float)])
    plo, phi = float(np.min(pos)), float(np.max(pos))
    f = np.asarray(rsp["F_m"], float)
    flim = max(float(np.max(np.abs(f))) if f.size else 1.0, fmax or 0.0) * 1.05
    top, bottom = (40, 6, 430, 100), (40, 122, 430, 50)
    parts = [_polyline(t, rsp["r"], top, (plo, phi), "#000", "4 3"),
             _polyline(t, rsp["x_g"], top, (plo, phi), "#D55E00"),
             _polyline(t, f, bottom, (-flim, flim), "#CC79A7")]
    if fmax:
        for v in (fmax, -fmax):
            yv = 122 + 50 * (1 - (v + flim) / (2 * flim))
            parts.append(f'<line x1="40" x2="470" y1="{yv:.1f}" y2="{yv:.1f}" stroke="#444" '
                         'stroke-dasharray="3 3" stroke-width="0.8"/>')
    labels = (f'<text x="2" y="14" font-size="9">{phi:.3g} m</text>'
              f'<text x="2" y="106" font-size="9">{plo:.3g} m</text>'
              f'<text x="2" y="130" font-size="9">F_m</text>'
              f'<text x="2" y="170" font-size="9">{flim:.3g} N</text>'
              f'<text x="40" y="186" font-size="9">0 s</text>'
              f'<text x="440" y="186" font-size="9">{t[-1]:.3g} s</text>')
    return ('<svg xmlns="http://www.w3.org/2000/svg" width="480" height="190" '
            'role="img" aria-label="gripper, reference and motor force against time">'
            + "".join(parts) + labels + "</svg>")


def _axis(v, log: bool):
    import numpy as np

    v = np.asarray(v, float)
    return np.log10(np.maximum(v, 1e-300)) if log else v


def svg_chart(series: Sequence[tuple[Any, Any, str, str]], size: tuple[int, int],
              log: tuple[bool, bool], ylabel: str, xlabel: str,
              hlines: Sequence[float] = ()) -> str:
    """Curves ``(x, y, colour, dash)`` as one inline SVG of ``size`` px, log or linear on
    each axis (``log`` = (x, y)), the ranges and labels written at the corners, dashed
    grey horizontal reference lines at ``hlines`` (no script, no file)."""
    import numpy as np

    w, h = size
    box = (46, 6, w - 56, h - 30)
    pts = [(_axis(x, log[0]), _axis(y, log[1])) for x, y, _, _ in series]
    ok = [(x[np.isfinite(x) & np.isfinite(y)], y[np.isfinite(x) & np.isfinite(y)])
          for x, y in pts]
    xs = np.concatenate([np.zeros(0)] + [x for x, _ in ok])
    ys = np.concatenate([np.zeros(0)] + [y for _, y in ok] + [_axis(hlines, log[1])])
    if xs.size == 0:
        return '<p class="small">nothing finite to draw</p>'
    x0, x1, y0, y1 = float(xs.min()), float(xs.max()), float(ys.min()), float(ys.max())
    x1, y1 = (x1 if x1 > x0 else x0 + 1.0), (y1 if y1 > y0 else y0 + 1.0)

    def px(x, y):
        return (box[0] + box[2] * (x - x0) / (x1 - x0),
                box[1] + box[3] * (1 - (y - y0) / (y1 - y0)))

    parts = [f'<rect x="{box[0]}" y="{box[1]}" width="{box[2]}" height="{box[3]}" '
             'fill="none" stroke="#bbb" stroke-width="0.6"/>']
    for v in _axis(hlines, log[1]) if hlines else ():
        _, yv = px(x0, float(v))
        parts.append(f'<line x1="{box[0]}" x2="{box[0] + box[2]}" y1="{yv:.1f}" '
                     f'y2="{yv:.1f}" stroke="#666" stroke-dasharray="3 3" '
                     'stroke-width="0.7"/>')
    for (x, y), (_, _, colour, dash) in zip(ok, series, strict=True):
        if x.size:
            a, b = px(x, y)
            p = " ".join(f"{u:.1f},{v:.1f}" for u, v in zip(a, b, strict=True))
            extra = f' stroke-dasharray="{dash}"' if dash else ""
            parts.append(f'<polyline fill="none" stroke="{colour}" stroke-width="1"{extra} '
                         f'points="{p}"/>')

    def tick(v, is_log):
        return f"{10 ** v:.3g}" if is_log else f"{v:.3g}"

    parts.append(f'<text x="2" y="14" font-size="9">{tick(y1, log[1])}</text>'
                 f'<text x="2" y="{box[1] + box[3]}" font-size="9">{tick(y0, log[1])}</text>'
                 f'<text x="2" y="{box[1] + box[3] / 2 + 3:.0f}" font-size="9">'
                 f"{html.escape(ylabel)}</text>"
                 f'<text x="{box[0]}" y="{h - 8}" font-size="9">{tick(x0, log[0])}</text>'
                 f'<text x="{box[0] + box[2] / 2 - 30:.0f}" y="{h - 8}" font-size="9">'
                 f"{html.escape(xlabel)}</text>"
                 f'<text x="{box[0] + box[2] - 30}" y="{h - 8}" font-size="9">'
                 f"{tick(x1, log[0])}</text>")
    return (f'<svg xmlns="http://www.w3.org/2000/svg" width="{w}" height="{h}" role="img" '
            f'aria-label="{html.escape(ylabel)} against {html.escape(xlabel)}">'
            + "".join(parts) + "</svg>")


#: Colours of the frozen lengths of a drill-down loop sketch (shortest, middle, longest).
_LENGTH_COLOURS = ("#0072B2", "#009E73", "#D55E00")


def loop_sketch(curves) -> str:
    """|L| (solid), |S| (dashed) and |T| (dotted) of a design's drive loop at each frozen
    length (:func:`cddopt.study.loop_figures.design_loop_curves`) as inline SVG, with
    |L| = 1 and the robust limit |S| = 2 as references."""
    import numpy as np

    series, names = [], []
    for (length, f, L), colour in zip(curves, _LENGTH_COLOURS, strict=False):
        S = 1.0 / (1.0 + L)
        series += [(f, np.abs(L), colour, ""), (f, np.abs(S), colour, "5 3"),
                   (f, np.abs(L * S), colour, "1 2")]
        names.append(f'<span style="color:{colour}">l = {length:.3g} m</span>')
    return (svg_chart(series, (480, 200), (True, True), "|L|,|S|,|T|", "frequency [Hz]",
                      hlines=(1.0, 2.0))
            + '<p class="small">The drive\'s loop: |L| solid, |S| dashed, |T| dotted, at '
            + ", ".join(names) + "; grey: 1 and the robust limit |S| = 2.</p>")


def margins_sketch(mg) -> str:
    """PM and M_S of a design against l, as the run stored them on its frozen grid."""
    import numpy as np

    ls = np.asarray(mg["length"], float)
    if ls.size < 2:
        return ""
    pm = svg_chart([(ls, mg["phase_margin_deg"], "#0072B2", "")], (235, 130),
                   (False, False), "PM [deg]", "l [m]")
    ms = svg_chart([(ls, mg["m_s"], "#D55E00", "")], (235, 130), (False, False), "M_S",
                   "l [m]", hlines=(2.0,))
    return (pm + ms + '<p class="small">Margins against the free length l (frozen '
            "lengths, scheduled gains): the smallest phase margin over the 0 dB crossings "
            "and M_S (grey: the robust limit 2).</p>")


def _loop_parts(results: dict[str, Any]):
    """What the drill-down's loop sketches need: the LPV model of every radius (no FE),
    the frame, the derivative filter and the drive; None if the models are not there."""
    from cddopt.study.figures import load_models, study_of
    from cddopt.study.physics import drive_options, frame_params

    try:
        models = load_models(results, reduced_for=[])
    except (ValueError, KeyError, OSError):
        return None
    study = study_of(results)
    return (models, frame_params(study), 2 * math.pi * study.controller.derivative_freq_hz,
            drive_options(study))


def _design_loops(job: dict[str, Any], parts) -> str:
    """The drill-down's loop sketch and margins against l of one design."""
    from cddopt.study.loop_figures import design_loop_curves, design_margins

    if parts is None or not job.get("done") or "result" not in job:
        return '<p class="small">no loop: the models of this run are not stored</p>'
    models, frame, wd, drive = parts
    m = next((v for r, v in models.items() if math.isclose(r, float(job["radius"]))), None)
    if m is None:
        return '<p class="small">no loop: no model of this radius</p>'
    out = loop_sketch(design_loop_curves(job, m, frame, wd, drive))
    mg = design_margins(job)
    return out + (margins_sketch(mg) if mg is not None else "")


def _drill_down(results: dict[str, Any], tables: Mapping[str, list[dict[str, Any]]],
                study: dict[str, Any]) -> list[str]:
    """Every design of the design space: its numbers, its response, its drive loop (L,
    S, T at the frozen lengths) and its margins against l, folded (``<details>``), linked
    from its row's ``job`` cell; all inline SVG (no image file, no script)."""
    rows = tables.get("design_space") or []
    if not rows:
        return []
    fmax = (study.get("controller") or {}).get("force_limit")
    skip = {"trajectory", "controller", "job", "verdict", "status"}
    parts = _loop_parts(results)
    out = ['<h2 id="designs">Every design: responses and loops</h2>',
           '<p class="small">Gripper x_g (orange) and reference r (dashed) above, motor '
           "force F_m with ±F_max (dashed) beneath; the drive's loop L, S, T frozen at the "
           "shortest, middle and longest length of the grid, and the margins against l; "
           "the worst margins and the crossover range are in the table.</p>"]
    for r in rows:
        j = results["jobs"].get(r["job"].replace("/", "__")) or {}
        sketch = design_sketch(j["response"], fmax) if "response" in j else \
            "<p>no response stored</p>"
        facts = "; ".join(f"{k} {format_cell(v)}" for k, v in r.items()
                          if k not in skip and not k.startswith(("K", "front")))
        out.append(f'<details id="design-{_e(r["job"])}"><summary><b>{_e(r["trajectory"])}, '
                   f"{_e(_mm(r['radius [m]']))}, {_e(r['controller'])}</b> — "
                   f"{_e(r['verdict'])}</summary>{sketch}{_design_loops(j, parts)}"
                   f'<p class="small">{_e(facts)}</p></details>')
    return out


class _FigureHTML:
    """A figure's HTML, numbered in the order the page shows them (PNG rendered if missing)."""

    def __init__(self, images: Mapping[str, bytes] | None) -> None:
        self.images = dict(images or {})
        self.number: dict[str, int] = {}

    def __call__(self, f: StudyFigure) -> str:
        png = self.images.get(f.name)
        if png is None:
            png = self.images[f.name] = figure_bytes(f, "png")
        self.number.setdefault(f.name, len(self.number) + 1)
        return _figure(f, png, self.number[f.name])


def _head(results: dict[str, Any], tables: Mapping[str, list[dict[str, Any]]],
          study: dict[str, Any]) -> list[str]:
    """Doctype, title, style, heading, lead paragraph and the navigation bar."""
    meta = results["meta"]
    n_jobs = len(results["jobs"])
    n_done = sum(1 for j in results["jobs"].values() if j.get("done"))
    return ["<!DOCTYPE html>", '<html lang="en"><head><meta charset="utf-8">',
            '<meta name="viewport" content="width=device-width, initial-scale=1">',
            f"<title>cddopt report — {_e(study['name'])}</title>",
            f"<style>{_CSS}</style></head><body>",
            f"<h1>cddopt study report — {_e(study['name'])}</h1>",
            f'<p class="lead">{_e(study.get("description") or "")}<br>'
            f"Radii {_e(', '.join(_mm(r) for r in study['radii']))}; nominal "
            f"{_e(_mm(study['nominal_radius']))}. {n_done} of {n_jobs} designs done, "
            f"{len(results['failures'])} with a problem. Run {_e(meta['created_utc'])}.</p>",
            '<nav><a href="#summary">Summary</a>'
            + ('<a href="#design">Design space</a><a href="#designs">Every design</a>'
               if tables.get("design_space") else "")
            + '<a href="#tables">Tables</a>'
            '<a href="#models">Models</a><a href="#responses">Responses</a>'
            '<a href="#loops">Loops</a><a href="#gains">Gains</a>'
            '<a href="#convergence">Convergence</a><a href="#study">Study file</a>'
            '<a href="#provenance">Provenance</a></nav>']


def _summary(tables: Mapping[str, list[dict[str, Any]]], figures: Sequence[StudyFigure],
             fig_html: _FigureHTML) -> list[str]:
    """Summary (verdict, figures, trade-off, conclusions), then the design space if any."""
    parts = ['<h2 id="summary">Summary: which beam, which controller</h2>',
             _verdict(tables) if tables.get("tradeoff") or not tables.get("design_space")
             else _design_verdict(tables)]
    parts += [fig_html(f) for f in figures if f.section == "summary"]
    if tables.get("tradeoff"):
        parts.append(_table("tradeoff", tables["tradeoff"]))
    if tables.get("conclusions"):
        parts.append(_table("conclusions", tables["conclusions"]))
    if tables.get("design_space"):
        parts.append('<h2 id="design">Design space: Pareto fronts and robustness</h2>')
        if tables.get("tradeoff"):  # else it is the summary already
            parts.append(_design_verdict(tables))
        parts += [fig_html(f) for f in figures if f.section == "design"]
        for name in ("pareto", "design_space", "robustness"):
            if tables.get(name):
                parts.append(_table(name, tables[name]))
    return parts


#: The figure sections after the tables: id, title, and what "none" means there.
_FIGURE_SECTIONS = (
    ("models", "Models: Bode plots, pole/zero loci and maps", "no model figures"),
    ("responses", "Closed-loop responses and motor force",
     "the paper's tables are not part of this study; the responses of the "
     "designs on the fronts are in the design-space section"),
    ("loops", "Loop gain, S and T of the fixed-length designs",
     "no fixed-length design of the paper's tables in this run"),
    ("gains", "Gains against length", "no LPV schedule of the paper's tables"),
    ("convergence", "Optimiser convergence",
     "the tuning results of this run carry no cost history"))


def _tables_and_figures(tables: Mapping[str, list[dict[str, Any]]],
                        figures: Sequence[StudyFigure], fig_html: _FigureHTML) -> list[str]:
    """The paper's tables and the failures, then one section per figure kind."""
    parts = ['<h2 id="tables">Tables</h2>']
    for name in ("table1", "table2", "table3", "table4", "failures"):
        if tables.get(name):
            parts.append(_table(name, tables[name]))
    for sec, title, none in _FIGURE_SECTIONS:
        parts.append(f'<h2 id="{sec}">{_e(title)}</h2>')
        figs = [f for f in figures if f.section == sec]
        if not figs:
            parts.append(f'<p class="small">None in this run: {_e(none)}.</p>')
        parts += [fig_html(f) for f in figs]
    return parts


def _provenance(meta: dict[str, Any], study: dict[str, Any]) -> list[str]:
    """The study file and the provenance tables (run, package versions, cache keys)."""
    parts = ['<h2 id="study">Study file</h2>', f"<pre>{_e(meta['study_file'])}</pre>",
             '<h2 id="provenance">Provenance</h2>']
    parts.append(_kv_table("provenance-run", "Run", [
        ("study", study["name"]), ("created (UTC)", meta["created_utc"]),
        ("cache hits per stage", meta.get("cache_hits", "")),
        ("cache misses per stage", meta.get("cache_misses", ""))]))
    pk = json.loads(meta["packages"])
    parts.append(_kv_table("provenance-packages", "Package versions", sorted(pk.items())))
    keys = json.loads(meta["cache_keys"])
    rows = [(f"r = {r} m, {stage}", k) for r, ks in sorted(keys.get("models", {}).items())
            for stage, k in ks.items()]
    rows += [(job, k) for job, k in keys.get("tuning", {}).items()]
    parts.append(_kv_table("provenance-keys", "Cache keys (stage entries of this run)", rows))
    return parts
