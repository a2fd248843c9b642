"""One self-contained HTML report: tables, embedded PNG figures and an offline 3D map viewer.

:class:`Report` holds plain data (numbers, strings, PNG bytes, a scene of polygons and paths);
:func:`render_report` turns it into a single HTML document with no external resources: figures are
``data:image/png;base64`` URIs, the viewer (``viewer.js``) and stylesheet (``style.css``) are inlined
and the scene is inline JSON. Every string that comes from data (dataset names, folder names, settings,
captions) is HTML-escaped, and the JSON is written so that it cannot close its ``<script>`` element.
"""

from __future__ import annotations

import base64
import html
import json
import math
import os
from dataclasses import dataclass, field
from datetime import UTC, datetime
from importlib import resources
from pathlib import Path

from ..outputs import json_safe

__all__ = ["Figure", "Report", "TableRow", "render_report", "safe_json", "write_report"]


@dataclass
class TableRow:
    """One line of the comparison table (errors in metres and degrees, runtime in ms per scan).

    ``paper_max_position`` is the paper's maximum position error for this filter on the real
    Hannover data (``None`` when the paper gives none).
    """

    name: str
    mean_position: float
    max_position: float
    rmse_position: float = float("nan")
    mean_rotation_deg: float = float("nan")
    max_rotation_deg: float = float("nan")
    runtime_ms: float = float("nan")
    nees: float = float("nan")
    paper_max_position: float | None = None
    note: str = ""


@dataclass
class Figure:
    """A PNG figure with its caption."""

    caption: str
    png: bytes


@dataclass
class TextTable:
    """A further table of plain text cells (escaped when rendered), e.g. the batch reference."""

    title: str
    header: list[str]
    rows: list[list[str]]
    caption: str = ""


@dataclass
class Report:
    """Everything the report shows.

    Attributes:
        title, subtitle: headings (subtitle e.g. the dataset).
        rows: the comparison table; ``baseline`` the name of the row the ratios refer to.
        figures: PNG figures in order.
        settings: name → value pairs (shown as a table; nested dicts are flattened with dots).
        scene: the 3D viewer's data: ``{"planes": [{"id", "polygon": [[x,y,z]..], "normal"}],
            "trajectories": [{"name", "color", "points": [[x,y,z]..], "dashed"}]}``; ``None`` hides it.
        paragraphs: free text shown under the table (escaped).
        verdicts: one-line comparisons (e.g. paired differences), shown as a list (escaped).
        tables: further tables shown after the comparison (e.g. the batch smoothing reference).
        columns: header of a comparison column by key (:data:`COLUMNS`); ``""`` hides it.
        settings_by_filter: filter → its settings (nested dicts flattened), shown as one table with
            a column per filter; rows where the filters differ are marked.
    """

    title: str
    subtitle: str = ""
    rows: list[TableRow] = field(default_factory=list)
    figures: list[Figure] = field(default_factory=list)
    settings: dict = field(default_factory=dict)
    scene: dict | None = None
    paragraphs: list[str] = field(default_factory=list)
    verdicts: list[str] = field(default_factory=list)
    baseline: str | None = None
    tables: list[TextTable] = field(default_factory=list)
    settings_by_filter: dict[str, dict] = field(default_factory=dict)
    columns: dict[str, str] = field(default_factory=dict)


def safe_json(data) -> str:
    """JSON text safe inside an HTML ``<script>`` element: ``<``, ``>``, ``&`` and U+2028/9 escaped.

    The escapes are JSON string escapes, so ``JSON.parse`` returns the original strings. NaN and
    infinities become ``null``.
    """
    text = json.dumps(json_safe(data), separators=(",", ":"), ensure_ascii=False)
    for ch, esc in (("<", "\\u003c"), (">", "\\u003e"), ("&", "\\u0026"),
                    ("\u2028", "\\u2028"), ("\u2029", "\\u2029")):
        text = text.replace(ch, esc)
    return text


def _e(value) -> str:
    return html.escape(str(value), quote=True)


def _num(v: float | None, digits: int = 3) -> str:
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return f"{v:.{digits}g}" if abs(v) < 10 ** digits else f"{v:.0f}"


def _flatten(d: dict, prefix: str = "") -> list[tuple[str, object]]:
    out: list[tuple[str, object]] = []
    for k, v in d.items():
        key = f"{prefix}{k}"
        if isinstance(v, dict):
            out += _flatten(v, key + ".")
        else:
            out.append((key, v))
    return out


def _asset(name: str) -> str:
    return resources.files("sigmaslam.report").joinpath(name).read_text(encoding="utf-8")


#: the comparison table's columns: key → (default header, TableRow attribute); ``Report.columns``
#: renames a column or hides it (an empty header)
COLUMNS: dict[str, tuple[str, str]] = {
    "mean_position": ("mean position error [m]", "mean_position"),
    "max_position": ("max position error [m]", "max_position"),
    "rmse_position": ("RMSE [m]", "rmse_position"),
    "mean_rotation": ("mean rotation error [°]", "mean_rotation_deg"),
    "max_rotation": ("max rotation error [°]", "max_rotation_deg"),
    "runtime_ms": ("filter time per scan [ms]", "runtime_ms"),
    "nees": ("NEES", "nees"),
}


def _table(rows: list[TableRow], baseline: str | None, columns: dict[str, str] | None = None) -> str:
    base = next((r for r in rows if r.name == baseline), None)
    has_paper = any(r.paper_max_position is not None for r in rows)
    names = {k: (columns or {}).get(k, h) for k, (h, _) in COLUMNS.items()}
    shown = [k for k in COLUMNS if names[k]]
    head = ["filter"] + [names[k] for k in shown]
    if base is not None and "max_position" in shown:
        head.insert(shown.index("max_position") + 2, f"max vs {base.name}")
    if has_paper:
        head.append("paper: max position error [m] (real Hannover set)")
    lines = ["<div class='scroll'><table class='results'><thead><tr>"
             + "".join(f"<th>{_e(h)}</th>" for h in head) + "</tr></thead><tbody>"]
    best = min((r.max_position for r in rows if math.isfinite(r.max_position) and r.name != baseline),
               default=None)
    # "best" only when one filter is lower to the digits shown; equal numbers are a tie, not best
    n_best = sum(1 for r in rows if best is not None and r.name != baseline
                 and _num(r.max_position) == _num(best))
    n_filters = sum(1 for r in rows if r.name != baseline)
    for r in rows:
        is_best = (best is not None and r.name != baseline and n_best == 1 and n_filters > 1
                   and _num(r.max_position) == _num(best))
        note = f" <small>{_e(r.note)}</small>" if r.note else ""
        cells = [f"<th scope='row'>{_e(r.name)}{note}</th>"]
        for k in shown:
            cls = " class='best'" if is_best and k == "max_position" else ""
            cells.append(f"<td{cls}>{_num(getattr(r, COLUMNS[k][1]))}</td>")
            if k == "max_position" and base is not None:
                ratio = r.max_position / base.max_position if base.max_position else float("nan")
                cells.append(f"<td>{_num(ratio, 2)}×</td>")
        if has_paper:
            cells.append(f"<td>{'≈ ' + _num(r.paper_max_position, 2) if r.paper_max_position else '–'}</td>")
        lines.append("<tr>" + "".join(cells) + "</tr>")
    lines.append("</tbody></table></div>")
    return "\n".join(lines)


def _settings_table(by_filter: dict[str, dict]) -> str:
    """Settings with one column per filter; a row whose values differ between filters is marked."""
    flat = {name: dict(_flatten(s)) for name, s in by_filter.items()}
    keys: list[str] = []
    for f in flat.values():
        keys += [k for k in f if k not in keys]
    names = list(flat)
    head = "<th>setting</th>" + "".join(f"<th>{_e(n)}</th>" for n in names)
    body = []
    for k in keys:
        vals = [flat[n].get(k, "–") for n in names]
        differs = len({json.dumps(json_safe(v), sort_keys=True, default=str) for v in vals}) > 1
        cls = " class='differs'" if differs else ""
        body.append(f"<tr{cls}><th scope='row'>{_e(k)}</th>" + "".join(f"<td>{_e(v)}</td>" for v in vals)
                    + "</tr>")
    return (f"<div class='scroll'><table class='settings'><thead><tr>{head}</tr></thead>"
            f"<tbody>{''.join(body)}</tbody></table></div>")


def render_report(report: Report) -> str:
    """The complete HTML document of ``report`` (a string; see :func:`write_report`)."""
    parts = [
        "<!DOCTYPE html>",
        "<html lang='en'><head><meta charset='utf-8'>",
        "<meta name='viewport' content='width=device-width, initial-scale=1'>",
        # no network: only inline styles, scripts and data: images
        "<meta http-equiv='Content-Security-Policy' content=\"default-src 'none'; "
        "img-src data:; style-src 'unsafe-inline'; script-src 'unsafe-inline'\">",
        f"<title>{_e(report.title)}</title>",
        f"<style>{_asset('style.css')}</style>",
        "</head><body><main>",
        f"<h1>{_e(report.title)}</h1>",
    ]
    if report.subtitle:
        parts.append(f"<p class='subtitle'>{_e(report.subtitle)}</p>")
    stamp = datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC")
    parts.append(f"<p class='stamp'>Generated by sigmaslam on {_e(stamp)}.</p>")
    if report.rows:
        parts += ["<section><h2>Comparison</h2>", _table(report.rows, report.baseline, report.columns)]
        parts += [f"<p>{_e(p)}</p>" for p in report.paragraphs]
        if report.verdicts:
            parts.append("<ul class='verdicts'>" + "".join(f"<li>{_e(v)}</li>" for v in report.verdicts)
                         + "</ul>")
        parts.append("</section>")
    elif report.paragraphs:
        parts += [f"<p>{_e(p)}</p>" for p in report.paragraphs]
    for t in report.tables:
        head = "".join(f"<th>{_e(h)}</th>" for h in t.header)
        body = "".join("<tr>" + "".join(f"<td>{_e(c)}</td>" for c in row) + "</tr>" for row in t.rows)
        parts += [f"<section><h2>{_e(t.title)}</h2>",
                  f"<div class='scroll'><table class='results'><thead><tr>{head}</tr></thead>"
                  f"<tbody>{body}</tbody></table></div>"]
        if t.caption:
            parts.append(f"<p>{_e(t.caption)}</p>")
        parts.append("</section>")
    if report.scene is not None:
        viewer = _asset("viewer.js").replace("</", "<\\/")  # cannot end the script element early
        n_planes = len(report.scene.get("planes", []))
        parts += [
            "<section><h2>3D map</h2>",
            f"<p class='hint'>{n_planes} plane landmarks with the estimated and true paths. Drag to rotate, "
            "wheel to zoom, shift-drag (or right-drag) to pan, double-click to reset.</p>",
            "<div class='viewer'><canvas id='map3d' aria-label='3D map'></canvas>"
            "<div id='map3d-layers' class='layers'></div></div>",
            f"<script type='application/json' id='scene-data'>{safe_json(report.scene)}</script>",
            f"<script>{viewer}</script>",
            "</section>",
        ]
    if report.figures:
        parts.append("<section><h2>Figures</h2>")
        for fig in report.figures:
            data = base64.b64encode(fig.png).decode("ascii")
            parts.append(f"<figure><img alt='{_e(fig.caption)}' src='data:image/png;base64,{data}'>"
                         f"<figcaption>{_e(fig.caption)}</figcaption></figure>")
        parts.append("</section>")
    if report.settings or report.settings_by_filter:
        parts.append("<section><h2>Settings</h2>")
        if report.settings:
            rows = "".join(f"<tr><th scope='row'>{_e(k)}</th><td>{_e(v)}</td></tr>"
                           for k, v in _flatten(report.settings))
            parts.append(f"<div class='scroll'><table class='settings'><tbody>{rows}</tbody></table></div>")
        if report.settings_by_filter:
            parts += ["<h3>Per filter</h3>",
                      "<p class='hint'>Each filter's own settings (its run.json); highlighted rows differ "
                      "between the filters.</p>" if len(report.settings_by_filter) > 1 else "",
                      _settings_table(report.settings_by_filter)]
        parts.append("</section>")
    parts += ["</main></body></html>", ""]
    return "\n".join(parts)


def write_report(path: str | os.PathLike[str], report: Report) -> Path:
    """Write the report to ``path`` (via a temporary file, renamed at the end) and return the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.partial")
    tmp.write_text(render_report(report), encoding="utf-8")
    os.replace(tmp, path)
    return path
