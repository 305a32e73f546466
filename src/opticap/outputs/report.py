"""The quality report of a take: ``report.html``, ``report.md``, ``quality.json`` and PNGs.

:func:`write_report` assesses the take (:func:`opticap.outputs.quality.assess`) unless a
:class:`~opticap.outputs.quality.Quality` is given, draws the figures of
:mod:`opticap.outputs.plots`, and writes into one folder:

``report.html``
    self-contained: the PNGs embedded as base64 ``data:`` URIs, a small CSS; the
    warnings at the top in plain words, then tables per camera, per marker, of the
    identity events and of the calibration, then the figures.
``report.md``
    the same warnings and tables in Markdown, linking the PNG files beside it.
``quality.json``
    ``format = "opticap-quality"``, ``version`` (:data:`QUALITY_FORMAT_VERSION`), then
    :meth:`Quality.as_dict() <opticap.outputs.quality.Quality.as_dict>`.
``markers_xyz.png``, ``residuals.png``, ``coverage.png``
    (the last two only with a rig; ``residuals.png`` needs the blobs too).
"""

from __future__ import annotations

import base64
import html
import json
import math
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any

from opticap.fileio import write_text
from opticap.model.trajectories import Trajectories
from opticap.outputs.quality import Quality, Reprojection, ReprojectionSummary, assess, reproject

if TYPE_CHECKING:
    from opticap.model.blobs import Blobs
    from opticap.model.rig import Rig

__all__ = ["QUALITY_FORMAT_VERSION", "ReportPaths", "write_report"]

#: ``version`` of ``quality.json`` (``format = "opticap-quality"``).
QUALITY_FORMAT_VERSION = 1

_CSS = """
body { font-family: system-ui, sans-serif; margin: 2em auto; max-width: 70em; color: #222; }
h1 { font-size: 1.5em; } h2 { font-size: 1.15em; margin-top: 1.6em; }
table { border-collapse: collapse; margin: 0.5em 0; font-size: 0.85em; }
th, td { border: 1px solid #ccc; padding: 0.2em 0.6em; text-align: right; }
th:first-child, td:first-child { text-align: left; }
th { background: #f0f0f0; }
ul.warnings li { color: #8a3b00; margin: 0.2em 0; }
p.ok { color: #1b6e20; }
img { max-width: 100%; border: 1px solid #ddd; margin: 0.5em 0; }
"""


@dataclass(frozen=True)
class ReportPaths:
    """The files :func:`write_report` wrote (``None`` for a figure not drawn)."""

    folder: Path
    html: Path
    markdown: Path
    json: Path
    markers_png: Path
    residuals_png: Path | None
    coverage_png: Path | None


def _fmt(value: Any, digits: int = 2) -> str:
    if value is None:
        return "–"
    if isinstance(value, bool):
        return "yes" if value else "no"
    if isinstance(value, int):
        return str(value)
    if isinstance(value, float):
        return "–" if not math.isfinite(value) else f"{value:.{digits}f}"
    return str(value)


def _pct(value: float) -> str:
    return "–" if not math.isfinite(value) else f"{100 * value:.0f} %"


def _tables(q: Quality) -> list[tuple[str, list[str], list[list[str]]]]:
    """(title, header, rows) of every table of the report."""
    tables = []
    if q.cameras:
        tables.append(
            (
                "Cameras",
                [
                    "camera",
                    "blobs / frame",
                    "explained",
                    "found",
                    "residual median px",
                    "p95 px",
                    "RMS px",
                    "matched",
                ],
                [
                    [
                        c.name,
                        _fmt(c.blobs_per_frame_median, 1),
                        _pct(c.explained_fraction),
                        _pct(c.found_fraction),
                        _fmt(c.residual_median_px),
                        _fmt(c.residual_p95_px),
                        _fmt(c.residual_rms_px),
                        str(c.matched),
                    ]
                    for c in q.cameras
                ],
            )
        )
    cam_names = [c.name for c in q.cameras]
    tables.append(
        (
            "Markers",
            [
                "marker",
                "complete",
                "measured",
                "predicted",
                "filled",
                "gaps",
                "longest gap s",
                "fills",
                *[f"seen {n}" for n in cam_names],
            ],
            [
                [
                    m.id + ("" if m.labelled else " (track)"),
                    _pct(m.completeness),
                    str(m.measured),
                    str(m.predicted),
                    str(m.filled),
                    str(m.gaps),
                    _fmt(m.longest_gap_s),
                    str(m.fills),
                    *[_pct(c.marker_seen.get(m.id, math.nan)) for c in q.cameras],
                ]
                for m in q.markers
            ],
        )
    )
    ev = q.events
    rows = [
        ["split", _fmt(s.get("frame")), f"{s.get('track')} ({s.get('name')})"] for s in ev["splits"]
    ]
    rows += [
        ["unlabelled", "–", f"{u.get('track')}: {u.get('samples')} samples, {u.get('reason')}"]
        for u in ev["unlabelled"]
    ]
    rows += [
        [
            "ambiguity",
            _fmt(a.get("frame")),
            f"{a.get('new_track')} could be {', '.join(map(str, a.get('candidates') or []))}",
        ]
        for a in ev["ambiguities"]
    ]
    rows += [
        ["stitched", "", f"{j.get('joined')} continues {j.get('track')}"]
        for j in ev.get("stitched") or []
    ]
    rows += [
        ["rejoined", _fmt(j.get("frame")), f"{j['joined']} continues {j.get('track')} (distances)"]
        if "joined" in j
        else [
            "dropped",
            _fmt(j.get("frame")),
            f"{j.get('dropped_samples')} samples that contradict {j.get('track')}",
        ]
        for j in ev.get("rejoined") or []
    ]
    cut = [
        (ev.get("short_ends_cut") or 0, "at tracks' ends (a lost track's short last return)"),
        (ev.get("wrong_edges_cut") or 0, "at runs' edges (another marker's points)"),
    ]
    rows += [["cut", "–", f"{n} samples {where}"] for n, where in cut if n]
    tables.append(("Identity events", ["event", "frame", "what"], rows))
    cal = q.calibration
    if cal:
        rms = cal.get("rms_px") or {}
        rows = [[name, _fmt(v, 3)] for name, v in rms.items()]
        for key in ("method", "reference_camera", "wand_length_error_rms_mm"):
            if key in cal:
                rows.append([key, _fmt(cal[key], 3)])
        for key, v in (cal.get("floor") or {}).items():
            rows.append([f"floor {key}", _fmt(v, 3)])
        tables.append(("Calibration", ["camera / figure", "RMS px / value"], rows))
    return tables


def _html_table(header: list[str], rows: list[list[str]]) -> str:
    if not rows:
        return "<p>none</p>"
    head = "".join(f"<th>{html.escape(h)}</th>" for h in header)
    body = "".join(
        "<tr>" + "".join(f"<td>{html.escape(v)}</td>" for v in row) + "</tr>" for row in rows
    )
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


def _md_table(header: list[str], rows: list[list[str]]) -> str:
    if not rows:
        return "none\n"
    esc = [[v.replace("|", "\\|") for v in r] for r in rows]
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    lines += ["| " + " | ".join(r) + " |" for r in esc]
    return "\n".join(lines) + "\n"


def _summary(q: Quality) -> str:
    n_cam = len(q.cameras)
    return (
        f"{q.n_markers} markers, {q.n_frames} frames (take frames {q.first_frame}.."
        f"{q.first_frame + q.n_frames - 1}) at {q.frame_rate:g} Hz, {q.duration_s:.2f} s"
        + (f", {n_cam} cameras" if n_cam else "")
    )


def write_report(
    folder: str | Path,
    traj: Trajectories,
    *,
    rig: Rig | None = None,
    blobs: Blobs | None = None,
    quality: Quality | None = None,
    title: str | None = None,
    reprojection: Reprojection | ReprojectionSummary | None = None,
) -> ReportPaths:
    """Write the quality report of a take into ``folder`` (created if missing).

    Parameters
    ----------
    folder : str or Path
    traj : Trajectories
    rig, blobs : optional
        For the camera figures (both), the residual histograms (both) and the
        coverage map (rig).
    quality : Quality, optional
        Default: :func:`opticap.outputs.quality.assess` of the above.
    title : str, optional
        Default ``"opticap quality report"``.
    reprojection : Reprojection or ReprojectionSummary, optional
        Reused instead of running :func:`opticap.outputs.quality.reproject` again (a
        summary for a long take, :func:`opticap.outputs.quality.summarise_reprojection`).

    Returns
    -------
    ReportPaths
    """
    from opticap.outputs import plots

    out = Path(folder)
    out.mkdir(parents=True, exist_ok=True)
    if reprojection is None and rig is not None and blobs is not None:
        reprojection = reproject(traj, rig, blobs)
    q = quality or assess(traj, rig, blobs, reprojection=reprojection)
    title = title or "opticap quality report"

    figures: list[tuple[str, Path]] = []
    markers_png = plots.plot_marker_xyz(traj, out / "markers_xyz.png")
    figures.append(("Marker coordinates over time", markers_png))
    residuals_png = None
    if reprojection is not None:
        residuals_png = plots.plot_residual_histograms(reprojection, out / "residuals.png")
        figures.append(("Reprojection residuals per camera", residuals_png))
    coverage_png = None
    if rig is not None:
        coverage_png = plots.plot_coverage(rig, out / "coverage.png", traj)
        figures.append(("Capture volume coverage (top view)", coverage_png))

    record = {"format": "opticap-quality", "version": QUALITY_FORMAT_VERSION, **q.as_dict()}
    json_path = write_text(out / "quality.json", json.dumps(record, indent=1) + "\n")
    tables = _tables(q)

    # Markdown
    md = [f"# {title}", "", _summary(q), "", "## Warnings", ""]
    md += [f"- {w}" for w in q.warnings] or ["No warnings."]
    for name, header, rows in tables:
        md += ["", f"## {name}", "", _md_table(header, rows)]
    md += ["## Figures", ""]
    md += [f"![{cap}]({p.name})" + "\n" for cap, p in figures]
    md_path = write_text(out / "report.md", "\n".join(md).rstrip() + "\n")

    # HTML
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>",
        f"<h1>{html.escape(title)}</h1>",
        f"<p>{html.escape(_summary(q))}</p>",
        "<h2>Warnings</h2>",
    ]
    if q.warnings:
        parts.append(
            '<ul class="warnings">'
            + "".join(f"<li>{html.escape(w)}</li>" for w in q.warnings)
            + "</ul>"
        )
    else:
        parts.append('<p class="ok">No warnings.</p>')
    for name, header, rows in tables:
        parts += [f"<h2>{html.escape(name)}</h2>", _html_table(header, rows)]
    parts.append("<h2>Figures</h2>")
    for cap, p in figures:
        data = base64.b64encode(p.read_bytes()).decode("ascii")
        parts.append(
            f'<figure><img alt="{html.escape(cap)}" src="data:image/png;base64,{data}">'
            f"<figcaption>{html.escape(cap)}</figcaption></figure>"
        )
    parts.append("</body></html>")
    html_path = write_text(out / "report.html", "\n".join(parts) + "\n")
    return ReportPaths(
        folder=out,
        html=html_path,
        markdown=md_path,
        json=json_path,
        markers_png=markers_png,
        residuals_png=residuals_png,
        coverage_png=coverage_png,
    )
