"""An episode report as one HTML file that opens from disk: frames, decisions and timings, in order.

Pure: plain data in, a string out. Images are embedded as data URIs (no side files to lose, no
server), and the page needs no script to be read: a report must still open years later, from an
e-mail attachment, in any browser. Building the data from a recording is
:mod:`services.episode_view`'s job.
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass, field


@dataclass
class ReportDecision:
    """One decision line: what the policy did at a step, and why."""

    step: int
    actions: int
    branch: str
    reason: str
    primitive: str = ""
    outcome: str = ""
    error: str = ""
    compute_seconds: float = 0.0
    timings: dict[str, float] = field(default_factory=dict)


@dataclass
class ReportFrame:
    """One frame the policy looked at, drawn with what it saw (an encoded PNG or JPEG), and the
    decisions made on it."""

    title: str
    image: bytes
    mime: str = "image/jpeg"
    caption: str = ""
    decisions: list[ReportDecision] = field(default_factory=list)


@dataclass
class EpisodeReportData:
    """Everything the page shows. ``facts``: scenario, seed, outcome, verdict, commit, ...;
    ``decisions_before``: decisions made before the first frame (none, usually)."""

    title: str
    facts: dict[str, str] = field(default_factory=dict)
    frames: list[ReportFrame] = field(default_factory=list)
    decisions_before: list[ReportDecision] = field(default_factory=list)
    timings: dict[str, list[float]] = field(default_factory=dict)
    appendix: dict[str, dict[str, str]] = field(default_factory=dict)  # folded away at the end


STYLE = """
body { font-family: system-ui, sans-serif; margin: 16px; background: #fafafa; color: #222; }
h1 { font-size: 20px; margin: 0 0 8px 0; }
table.facts td { padding: 1px 12px 1px 0; }
section.frame { background: #fff; border: 1px solid #ddd; margin: 12px 0; padding: 8px; }
section.frame h2 { font-size: 16px; margin: 0 0 6px 0; }
section.frame img { display: block; width: 1032px; max-width: 100%; height: auto; }
table.decisions { border-collapse: collapse; font-size: 13px; margin-top: 6px; }
table.decisions td, table.decisions th { border-top: 1px solid #eee; padding: 2px 8px; text-align: left;
  vertical-align: top; }
td.num { text-align: right; font-variant-numeric: tabular-nums; }
.succeeded { color: #176b1d; } .refused { color: #8a5a00; } .failed, .stopped { color: #a11; }
table.timings td { padding: 1px 12px 1px 0; font-variant-numeric: tabular-nums; }
"""


def _decisions_table(rows: list[ReportDecision]) -> str:
    if not rows:
        return ""
    out = [
        '<table class="decisions"><tr><th>step</th><th>actions</th><th>branch</th><th>primitive</th>'
        "<th>outcome</th><th>compute s</th><th>reason</th></tr>"
    ]
    for d in rows:
        outcome = html.escape(d.outcome) + (f" ({html.escape(d.error)})" if d.error else "")
        compute = f"{d.compute_seconds:.2f}" if d.compute_seconds else ""
        timings = ", ".join(f"{k} {v:.2f}" for k, v in d.timings.items())
        reason = html.escape(d.reason) + (f"<br><small>{html.escape(timings)}</small>" if timings else "")
        out.append(
            f'<tr><td class="num">{d.step}</td><td class="num">{d.actions}</td>'
            f"<td>{html.escape(d.branch)}</td><td>{html.escape(d.primitive)}</td>"
            f'<td class="{html.escape(d.outcome)}">{outcome}</td><td class="num">{compute}</td>'
            f"<td>{reason}</td></tr>"
        )
    out.append("</table>")
    return "".join(out)


def _median(values: list[float]) -> float:
    s = sorted(values)
    n = len(s)
    return (s[n // 2] if n % 2 else (s[n // 2 - 1] + s[n // 2]) / 2) if n else float("nan")


def render_html(data: EpisodeReportData) -> str:
    """The whole page."""
    facts = "".join(
        f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>" for k, v in data.facts.items()
    )
    parts = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(data.title)}</title><style>{STYLE}</style></head><body>",
        f"<h1>{html.escape(data.title)}</h1>",
        f'<table class="facts">{facts}</table>',
    ]
    if data.timings:
        rows = "".join(
            f"<tr><td>{html.escape(k)}</td><td>median {_median(v):.2f} s</td><td>max {max(v):.2f} s</td>"
            f"<td>n = {len(v)}</td></tr>"
            for k, v in data.timings.items()
            if v
        )
        parts.append(f'<h2 style="font-size:16px">Timings</h2><table class="timings">{rows}</table>')
    if data.decisions_before:
        table = _decisions_table(data.decisions_before)
        parts.append(f'<section class="frame"><h2>Before the first frame</h2>{table}</section>')
    for i, f in enumerate(data.frames, start=1):
        uri = f"data:{f.mime};base64,{base64.b64encode(f.image).decode('ascii')}"
        caption = f"<p>{html.escape(f.caption)}</p>" if f.caption else ""
        title = html.escape(f.title)
        parts.append(
            f'<section class="frame" id="frame-{i}"><h2>{title}</h2>'
            f'<img src="{uri}" alt="{title}">{caption}{_decisions_table(f.decisions)}</section>'
        )
    if not data.frames:
        parts.append("<p>No frame was recorded.</p>")
    for name, table in data.appendix.items():
        rows = "".join(
            f"<tr><td>{html.escape(k)}</td><td>{html.escape(v)}</td></tr>" for k, v in table.items()
        )
        parts.append(
            f'<details><summary>{html.escape(name)}</summary><table class="facts">{rows}</table></details>'
        )
    parts.append("</body></html>")
    return "\n".join(parts)
