"""The report of one run: ``report.md`` and a self-contained ``report.html`` in its folder.

Both are rendered from one list of blocks (headings, paragraphs, tables, figures, code), so they
say the same thing: the mission and its settings, how the run went, every check against the
mission's tolerances with pass/fail, the per-phase metrics, formation changes, faults, the
timeline, and the figures (linked from the Markdown, embedded as base64 PNG in the HTML, so the
HTML file can be mailed on its own).
"""

from __future__ import annotations

import base64
import html
from dataclasses import dataclass
from pathlib import Path

import yaml


@dataclass(frozen=True)
class Heading:
    text: str
    level: int = 2


@dataclass(frozen=True)
class Paragraph:
    text: str


@dataclass(frozen=True)
class Table:
    header: list[str]
    rows: list[list[str]]


@dataclass(frozen=True)
class Figure:
    path: Path
    caption: str


@dataclass(frozen=True)
class Code:
    text: str
    summary: str


def _num(value, fmt: str = ".3f") -> str:
    return "-" if value is None else format(value, fmt)


def report_blocks(summary: dict, mission_yaml: str | None, figures: list[Path]) -> list:
    """The report's content from a run's ``summary.json`` dict (see ``swarm_bringup.cli``)."""
    metrics = summary["metrics"]
    mission = yaml.safe_load(mission_yaml) if mission_yaml else {}
    verdict = "PASS" if metrics["passed"] else "FAIL"
    blocks: list = [Heading(f"{summary.get('mission') or 'run'}: {verdict}", 1)]
    if mission.get("description"):
        blocks.append(Paragraph(mission["description"]))
    if summary.get("warning"):
        blocks.append(Paragraph(f"Warning: {summary['warning']}"))
    if summary.get("failure"):
        blocks.append(Paragraph(f"The run failed: {summary['failure']}"))
    rtf = summary.get("real_time_factor")
    run_rows = [
        ["runner", f"{summary.get('runner', '-')} ({summary.get('mode', '-')})"],
        ["simulated", f"{_num(summary.get('sim_time_s'), '.2f')} s"],
        ["wall time", f"{_num(summary.get('wall_time_s'), '.2f')} s"],
        ["real-time factor", f"{rtf:.2f}x" if rtf else "-"],
    ]
    if summary.get("processes"):
        run_rows.append(["processes", str(summary["processes"])])
    if summary.get("domain_id") is not None:
        run_rows.append(["ROS_DOMAIN_ID", str(summary["domain_id"])])
    if summary.get("interrupted"):
        run_rows.append(["interrupted", "yes (SIGINT)"])
    run_rows.append(["bag", "bag/ (MCAP, rosbag2 layout)"])
    blocks += [Heading("Run"), Table(["", ""], run_rows)]
    if mission:
        uavs = mission.get("uavs", [])
        rates = mission.get("rates", {})
        settings = [
            ["UAVs", ", ".join(u["name"] for u in uavs)],
            ["duration", f"{mission.get('duration_s', 0):g} s"],
            [
                "rates",
                f"physics {rates.get('physics_hz', 0):g} Hz,"
                f" control {rates.get('control_hz', 0):g} Hz",
            ],
        ]
        if mission.get("controller"):
            settings.append(["controller", str(mission["controller"].get("type", "-"))])
        for f in mission.get("faults", []):
            settings.append(
                ["fault", ", ".join(f"{k} {v}" for k, v in f.items())],
            )
        for d in mission.get("disturbances", []):
            settings.append(["disturbance", ", ".join(f"{k} {v}" for k, v in d.items())])
        blocks += [Heading("Mission settings"), Table(["", ""], settings)]
        tolerances = mission.get("tolerances", {})
        if tolerances:
            blocks.append(
                Table(["tolerance", "value"], [[k, f"{v:g}"] for k, v in tolerances.items()])
            )
    blocks += [
        Heading("Checks against the mission's tolerances"),
        Table(
            ["check", "value", "limit", "result"],
            [
                [
                    c["name"],
                    f"{c['value']:.4g}",
                    f"{c['kind']} {c['limit']:g}",
                    "pass" if c["passed"] else "**FAIL**",
                ]
                for c in metrics["checks"]
            ],
        ),
    ]
    phases = summary.get("phases") or []
    if phases:
        rows = []
        for p in phases:
            interval = f"{p['start_s']:.1f} - {p['end_s']:.1f} s"
            for name, s in p["tracking"].items():
                rows.append(
                    [
                        p["name"],
                        interval,
                        f"{name} (leads): tracking",
                        _num(s["rms_m"]),
                        _num(s["peak_m"]),
                        "-",
                    ]
                )
            for name, s in p["followers"].items():
                rows.append(
                    [
                        p["name"],
                        interval,
                        f"{name}: formation",
                        _num(s["rms_m"]),
                        _num(s["peak_m"]),
                        _num(s.get("peak_after_settle_m")),
                    ]
                )
            sep = p.get("min_separation")
            if sep:
                pair = " - ".join(sep["pair"])
                rows.append(
                    [
                        p["name"],
                        interval,
                        f"minimum separation ({pair})",
                        "-",
                        _num(sep["distance_m"]),
                        "-",
                    ]
                )
        blocks += [
            Heading("Per phase"),
            Paragraph(
                "Errors in metres. Tracking: |p - p_r| of the UAV that leads; formation:"
                " |d^d - d| (eq 15); 'after 10 s': the peak once the phase's transient is over;"
                " the separation row's peak column is the smallest distance."
            ),
            Table(
                ["phase", "interval", "what", "RMS [m]", "peak [m]", "peak after 10 s [m]"], rows
            ),
        ]
    fire = summary.get("fire")
    if fire and fire.get("detected_s") is not None:
        confirmed = (
            "was not confirmed"
            if fire["confirmed_s"] is None
            else f"was confirmed at {fire['confirmed_s']:.2f} s by {fire['confirmed_by']}"
        )
        blocks += [
            Heading("Fire"),
            Paragraph(
                f"The fire was detected at {fire['detected_s']:.2f} s by {fire['detected_by']}"
                f" and {confirmed}; {fire['alarms']} alarms, {fire['false_alarms']} false."
            ),
        ]
    reforms = summary.get("reformations") or []
    if reforms:
        blocks += [
            Heading("Formation changes"),
            Table(
                ["t [s]", "version", "re-formed after [s]", "peak error [m]"],
                [
                    [
                        f"{r['t_s']:.2f}",
                        str(r["version"]),
                        _num(r["settled_after_s"], ".2f"),
                        _num(r["peak_m"]),
                    ]
                    for r in reforms
                ],
            ),
        ]
    if metrics.get("faults"):
        blocks += [
            Heading("Faults"),
            Table(
                [
                    "UAV",
                    "rotor",
                    "γ",
                    "injected [s]",
                    "detected after [s]",
                    "estimate γ̂",
                    "outcome",
                ],
                [
                    [
                        f["uav"],
                        str(f["rotor"]),
                        f"{f['gamma']:g}",
                        f"{f['injected_s']:.2f}",
                        _num(f["latency_s"], ".2f"),
                        _num(f.get("estimate"), ".2f"),
                        str(f.get("outcome") or "-"),
                    ]
                    for f in metrics["faults"]
                ],
            ),
        ]
    for c in metrics.get("team_changes", []):
        followers = ", ".join(
            f"{n} re-formed in {_num(r['reform_s'], '.2f')} s" for n, r in c["followers"].items()
        )
        lead = f"; {c['promoted']} took the lead" if c.get("promoted") else ""
        blocks.append(
            Paragraph(f"{c['uav']} left the team at {c['lost_s']:.2f} s{lead}; {followers}.")
        )
    if figures:
        blocks.append(Heading("Figures"))
    for path in figures:
        blocks.append(Figure(path, path.stem.replace("_", " ")))
    timeline = summary.get("timeline") or []
    if timeline:
        blocks += [
            Heading("Timeline"),
            Table(
                ["t [s]", "event", "source", "message"],
                [[f"{e['t_s']:.2f}", e["kind"], e["source"], e["message"]] for e in timeline],
            ),
        ]
    if mission_yaml:
        blocks.append(Code(mission_yaml, "The mission as flown (every default filled in)"))
    return blocks


def _md_cell(text: str) -> str:
    return str(text).replace("|", "\\|").replace("\n", " ")


def to_markdown(blocks: list, base: Path) -> str:
    out = []
    for b in blocks:
        if isinstance(b, Heading):
            out.append(f"{'#' * b.level} {b.text}")
        elif isinstance(b, Paragraph):
            out.append(b.text)
        elif isinstance(b, Table):
            out.append("| " + " | ".join(_md_cell(h) for h in b.header) + " |")
            out.append("|" + "---|" * len(b.header))
            out += ["| " + " | ".join(_md_cell(c) for c in row) + " |" for row in b.rows]
        elif isinstance(b, Figure):
            out.append(f"![{b.caption}]({b.path.relative_to(base).as_posix()})")
        elif isinstance(b, Code):
            out.append(f"{b.summary}:\n\n```yaml\n{b.text.rstrip()}\n```")
        out.append("")
    return "\n".join(out)


_STYLE = (
    "body{font-family:sans-serif;max-width:1200px;margin:2em auto;padding:0 1em;color:#222}"
    "table{border-collapse:collapse;margin:0.5em 0 1.5em}td,th{border:1px solid #ccc;"
    "padding:0.25em 0.6em;text-align:left;font-size:0.9em}th{background:#f3f3f3}"
    "img{max-width:100%;border:1px solid #ddd;margin:0.5em 0}pre{background:#f7f7f7;"
    "padding:1em;overflow:auto}.fail{color:#b00;font-weight:bold}.pass{color:#070}"
)


def _html_cell(text: str) -> str:
    if text == "**FAIL**":
        return '<td class="fail">FAIL</td>'
    if text == "pass":
        return '<td class="pass">pass</td>'
    return f"<td>{html.escape(str(text))}</td>"


def to_html(blocks: list) -> str:
    title = next((b.text for b in blocks if isinstance(b, Heading)), "run")
    out = [
        "<!DOCTYPE html>",
        '<html lang="en"><head><meta charset="utf-8">',
        f"<title>{html.escape(title)}</title><style>{_STYLE}</style></head><body>",
    ]
    for b in blocks:
        if isinstance(b, Heading):
            out.append(f"<h{b.level}>{html.escape(b.text)}</h{b.level}>")
        elif isinstance(b, Paragraph):
            out.append(f"<p>{html.escape(b.text)}</p>")
        elif isinstance(b, Table):
            out.append("<table><tr>" + "".join(f"<th>{html.escape(h)}</th>" for h in b.header))
            out += ["<tr>" + "".join(_html_cell(c) for c in row) + "</tr>" for row in b.rows]
            out.append("</table>")
        elif isinstance(b, Figure):
            data = base64.b64encode(b.path.read_bytes()).decode("ascii")
            out.append(
                f'<figure><img alt="{html.escape(b.caption)}" src="data:image/png;base64,{data}">'
                f"<figcaption>{html.escape(b.caption)}</figcaption></figure>"
            )
        elif isinstance(b, Code):
            out.append(
                f"<details><summary>{html.escape(b.summary)}</summary>"
                f"<pre>{html.escape(b.text)}</pre></details>"
            )
    out.append("</body></html>")
    return "\n".join(out) + "\n"


def write_report(
    out_dir: Path, summary: dict, mission_yaml: str | None, figures: list[Path]
) -> tuple[Path, Path]:
    """Write ``report.md`` and ``report.html`` into ``out_dir``; returns their paths."""
    out_dir = Path(out_dir)
    blocks = report_blocks(summary, mission_yaml, [Path(f) for f in figures])
    md, page = out_dir / "report.md", out_dir / "report.html"
    md.write_text(to_markdown(blocks, out_dir))
    page.write_text(to_html(blocks))
    return md, page
