"""``report.html``: one static page per sol, for the person who reviews the commands.

What it shows (SPEC §4, paper §5.2): the sol's targets and commands in a Table IV-style
table (error before correction, correction vector, error after correction when a later sol
verified an earlier uplink), the products that could not be used, and for every stereo pair
both eyes with the predicted (kinematic, blue) and detected (green) ring, as in paper
Figures 13-15, beside every check with its value and limit. Numbers are in millimetres,
pixels and degrees, for people; the machine files keep metres and radians. Links and
pictures are relative, the CSS is inline: the folder can be copied or mailed as it is.
"""

from __future__ import annotations

import html
import math
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from epec_ground.base.errors import shown_text
from epec_ground.base.fileio import atomic_write_text
from epec_ground.checks import format_check_limit, format_check_quantity
from epec_ground.report.overlays import shows_rejected_detection

if TYPE_CHECKING:   # the pipeline imports this module to write its report
    from epec_ground.config import EpecConfig
    from epec_ground.pipeline.results import Observation, SolResult

_CSS = """
body { font: 15px/1.45 system-ui, -apple-system, "Segoe UI", Roboto, sans-serif;
       color: #1d232b; background: #f6f7f9; margin: 0; }
main { max-width: 1280px; margin: 0 auto; padding: 20px 28px 48px; }
h1 { font-size: 26px; margin: 4px 0 2px; }
h2 { font-size: 20px; margin: 32px 0 10px; border-bottom: 2px solid #d9dde3;
     padding-bottom: 4px; }
h3 { font-size: 16px; margin: 0 0 6px; }
.sub { color: #4a5563; margin: 0 0 14px; }
.badge { display: inline-block; padding: 2px 10px; border-radius: 12px; font-weight: 600;
         font-size: 13px; vertical-align: middle; }
.ok { background: #d6f5dd; color: #11592a; }
.bad { background: #fde0e0; color: #8a1414; }
.warn { background: #fff1cc; color: #6b4c00; }
table { border-collapse: collapse; background: #fff; margin: 6px 0 10px;
        box-shadow: 0 1px 2px rgba(0,0,0,.06); }
th, td { padding: 6px 10px; border-bottom: 1px solid #e5e8ec; text-align: left;
         vertical-align: top; }
th { background: #eef1f4; font-weight: 600; font-size: 13px; }
td.num { text-align: right; font-variant-numeric: tabular-nums; white-space: nowrap; }
tr.fail td { background: #fff5f5; }
.card { background: #fff; border: 1px solid #dfe3e8; border-radius: 8px; padding: 14px 16px;
        margin: 16px 0; }
.card.rejected { border-left: 6px solid #d23a3a; }
.card.accepted { border-left: 6px solid #2f9e55; }
.pair { display: flex; gap: 18px; flex-wrap: wrap; align-items: flex-start; }
.pair img { max-width: 740px; width: 100%; border: 1px solid #ccd2d9;
            image-rendering: pixelated; }
.legend { font-size: 13px; color: #4a5563; margin: 4px 0 0; }
.swatch { display: inline-block; width: 22px; height: 4px; vertical-align: middle;
          margin: 0 4px 0 10px; }
ul.problems li { margin: 2px 0; font-family: ui-monospace, Menlo, Consolas, monospace;
                 font-size: 13px; }
code { font-family: ui-monospace, Menlo, Consolas, monospace; font-size: 13px; }
.facts td { border: none; padding: 2px 12px 2px 0; }
.scroll { overflow-x: auto; }
td.ids { white-space: nowrap; font-size: 13px; }
td.why { max-width: 260px; font-size: 13px; }
table.glance td.num { font-size: 16px; }
td.joints { max-width: 150px; font-size: 13px; font-variant-numeric: tabular-nums; }
th { vertical-align: bottom; }
.muted { color: #6b7480; }
.small { font-size: 12px; white-space: nowrap; }
.reason { font-size: 12px; display: inline-block; max-width: 560px; }
td.ids { font-size: 12px; }
table.glance { min-width: 760px; }
th { white-space: normal; }
"""


def _e(text) -> str:
    """HTML-escaped, with names that are not text (control characters, bytes that are not
    UTF-8) shown escaped: the page is always valid UTF-8 (issue 26)."""
    return html.escape(shown_text(str(text)), quote=True)


def _mm(value_m, digits: int = 2) -> str:
    if value_m is None:
        return "—"
    value = float(value_m)
    return "—" if not math.isfinite(value) else f"{value * 1000:.{digits}f}"


def _vec_mm(vector_m, digits: int = 2) -> str:
    if vector_m is None:
        return "—"
    v = np.asarray(vector_m, dtype=float).reshape(-1)
    if not np.all(np.isfinite(v)):
        return "—"
    return "(" + ", ".join(f"{x * 1000:+.{digits}f}" for x in v) + ")"


def _px(vector_px) -> str:
    if vector_px is None:
        return "—"
    v = np.asarray(vector_px, dtype=float).reshape(-1)
    return "—" if not np.all(np.isfinite(v)) else f"({v[0]:.2f}, {v[1]:.2f})"


def _deg(joints_rad) -> str:
    if joints_rad is None:
        return "—"
    return ", ".join(f"{np.degrees(q):.2f}" for q in np.asarray(joints_rad, float).reshape(-1))


def _checks_table(checks) -> str:
    rows = []
    for c in checks:
        mark = ('<span class="badge warn">n/a</span>' if c.passed is None
                else '<span class="badge ok">pass</span>' if c.passed
                else '<span class="badge bad">FAIL</span>')
        rows.append(
            f'<tr class="{"fail" if c.passed is False else ""}"><td><code>{_e(c.name)}</code>'
            '</td>'
            f'<td class="num">{_e(format_check_quantity(c.name, c.value))}</td>'
            f'<td class="num">{_e(format_check_limit(c.name, c.limit))}</td><td>{mark}</td>'
            f'<td class="muted">{_e(c.detail)}</td></tr>')
    return ("<table><tr><th>check</th><th>value</th><th>limit</th><th>result</th>"
            "<th>detail</th></tr>" + "".join(rows) + "</table>")


def _observation_by_ids(result: SolResult, ids) -> Observation | None:
    for o in result.observations:
        if tuple(o.measurement.product_ids) == tuple(ids):
            return o
    return None


def _targets_section(result: SolResult) -> str:
    if not result.targets:
        return ("<h2>Targets</h2><p>No designated targets: monitoring mode. Every visible "
                "fiducial was measured and its correction vector recorded (paper §5.2, "
                "Figure 16).</p>")
    rows = []
    for t in result.targets:
        cmd = t.command
        imaged_at = "—"
        if cmd is not None and cmd.source == "fresh":
            o = _observation_by_ids(result, cmd.observations)
            if o is not None:     # the pre-placement stand-off the pair was imaged at
                imaged_at = _mm(np.linalg.norm(o.measurement.kinematic_position_m
                                               - t.target.position), 1)
        if t.verified:
            status = (f'<span class="badge ok">verified {_mm(t.verified_final_error_m)} mm'
                      '</span><br><span class="muted">' + "<br>".join(_e(r) for r in t.reasons)
                      + "</span>")
        elif t.uplink_path is not None:
            rel = Path(t.uplink_path).relative_to(result.out_dir).as_posix()
            kind = ('<span class="badge warn">re-correction</span>' if t.recorrection
                    else '<span class="badge ok">uplink</span>')
            status = (f'{kind}<br><a href="{_e(rel)}">{_e(Path(rel).name)}</a>'
                      + (f'<br><span class="muted">{_e(t.reasons[0])}</span>'
                         if t.recorrection else ""))
        else:
            words = "command rejected" if cmd is not None else "no command"
            status = (f'<span class="badge bad">{words}</span><br><span class="muted">'
                      + "<br>".join(_e(r) for r in t.reasons) + "</span>")
        source = f"<br><span class=muted>source: {_e(cmd.source)}</span>" if cmd else ""
        if cmd is not None and cmd.joints_rad is not None:
            status += (f'<br><span class="muted reason">joints (deg): '
                       f"{_e(_deg(cmd.joints_rad))}</span>")
        rows.append(
            f'<tr class="{"" if (t.uplink_path or t.verified) else "fail"}"><td>'
            f'<b>{_e(t.target.id)}</b>'
            f'<br><span class="muted small">{_vec_mm(t.target.position_m, 1)}</span></td>'
            f'<td class="why">{status}</td>'
            f'<td class="num">{_mm(None if cmd is None else np.linalg.norm(cmd.correction_m))}'
            '</td>'
            f'<td class="num">{_vec_mm(None if cmd is None else cmd.correction_m)}</td>'
            f'<td class="num">{imaged_at}</td>'
            f'<td class="num">{_uncertainty_cell(cmd)}</td>'
            f'<td class="ids">{"<br>".join(_e(i) for i in cmd.observations) if cmd else "—"}'
            f'{source}</td></tr>')
    return (
        "<h2>Targets and commands</h2>"
        "<p class=sub>As paper Table IV: the error before correction is where the arm "
        "model puts the fiducial minus where the cameras saw it (kinematic − vision), that "
        "is the correction vector; the command point is the target plus it. The pair is "
        "imaged at a stand-off behind the target along the approach; that distance is "
        "not part of the error.</p>"
        "<div class=scroll><table><tr><th>target<br><span class=muted>designated x, y, z "
        "(mm)</span></th><th>command</th>"
        "<th>error before correction (mm)<br><span class=muted>= |correction|</span></th>"
        "<th>correction vector x, y, z (mm)</th>"
        "<th>imaged at stand-off<br><span class=muted>mm from target</span></th>"
        "<th>95 % radius (mm)<br><span class=muted>largest "
        "term, alone</span></th><th>observation (left, right)</th></tr>"
        + "".join(rows) + "</table></div>")


def _uncertainty_cell(cmd) -> str:
    """The stated 95 % radius of the true final position and its largest term."""
    u = None if cmd is None else cmd.uncertainty
    if u is None:
        return "—"
    term = u.largest_term
    given = ("<br><span class=\"muted reason\">given the measured correction</span>"
             if getattr(u, "extra", {}).get("conditioned") else "")
    return (f"{_mm(u.p95_m)}<br><span class=muted>{_e(term)} "
            f"{_mm(u.terms_p95_m[term])}</span>{given}")


def _verifications_section(result: SolResult) -> str:
    if not result.verifications and not any(o.verification_problem for o in result.observations):
        return ""
    rows = []
    for v in result.verifications:
        rows.append(
            f"<tr><td><b>{_e(v.target_id)}</b></td><td class=num>{v.uplink_sol}</td>"
            f'<td class="ids">{_e(v.left_product_id)}<br>{_e(v.right_product_id)}</td>'
            f"<td class=num>{_vec_mm(v.correction_m)}</td>"
            f"<td class=num>{_vec_mm(v.final_error_m)}</td>"
            f"<td class=num><b>{_mm(v.final_error_norm_m)}</b></td>"
            f"<td class=num>{_verdict(v.final_error_norm_m, result.recorrect_threshold_m)}"
            "</td></tr>")
    for o in result.observations:
        if o.verification_problem:
            rows.append(f'<tr class="fail"><td><b>{_e(o.target_id)}</b></td><td>—</td>'
                        f'<td class="ids">{_e(o.measurement.left_product_id)}<br>'
                        f"{_e(o.measurement.right_product_id)}</td>"
                        f'<td colspan="4">{_e(o.verification_problem)}</td></tr>')
    return (
        "<h2>Verification of earlier commands</h2>"
        "<p class=sub>Pairs that image the arm at a command uplinked on an earlier sol: the "
        "final error is the detected fiducial (vision) minus the designated target, in 3-D "
        "(paper §5.2, Table IV); above the re-correction threshold "
        f"({_mm(result.recorrect_threshold_m, 1)} mm, verification.recorrect_threshold_m) "
        "the target needs a new command.</p>"
        "<table><tr><th>target</th><th>uplinked on sol</th><th>observation</th>"
        "<th>correction vector now (mm)</th><th>final error x, y, z (mm)</th>"
        "<th>error after correction (mm)</th><th>re-correction threshold</th></tr>"
        + "".join(rows) + "</table>")


def _verdict(final_m, threshold_m) -> str:
    """Within or above ``verification.recorrect_threshold_m``, as a badge."""
    if threshold_m is None or final_m is None or not math.isfinite(float(final_m)):
        return "—"
    if float(final_m) <= threshold_m:
        return '<span class="badge ok">within</span>'
    return '<span class="badge bad">above: re-correct</span>'


#: Badge class and words of each target status (``TargetOutcome.status``).
_STATUS_BADGES = {"uplink": ("ok", "uplink"), "verified": ("ok", "verified"),
                  "recorrection": ("warn", "re-correction uplink"),
                  "rejected": ("bad", "command rejected"), "no_command": ("bad", "no command")}


def _headline_section(result: SolResult) -> str:
    """The sol at a glance (first on the page): one row per target, or per verification
    of a monitoring sol: status, correction, stated 95 % radius, final error."""
    rows = []
    for t in result.targets:
        cmd = t.command
        u = None if cmd is None else cmd.uncertainty
        badge, status = _STATUS_BADGES.get(t.status, ("warn", t.status))
        why = "" if t.uplink_path or t.verified else (
            f'<br><span class="muted reason">{_e(t.reasons[0] if t.reasons else "")}</span>')
        final = "—" if t.verified_final_error_m is None else (
            f"{_mm(t.verified_final_error_m)} "
            f"{_verdict(t.verified_final_error_m, result.recorrect_threshold_m)}")
        rows.append(
            f'<tr class="{"" if (t.uplink_path or t.verified) else "fail"}">'
            f"<td><b>{_e(t.target.id)}</b></td>"
            f'<td><span class="badge {badge}">{_e(status)}'
            f"</span>{why}</td>"
            f'<td class="num">{_mm(None if cmd is None else np.linalg.norm(cmd.correction_m))}'
            f'</td><td class="num">{_mm(None if u is None else u.p95_m)}</td>'
            f'<td class="num">{final}</td></tr>')
    if not result.targets:
        for v in result.verifications:
            rows.append(
                f"<tr><td><b>{_e(v.target_id)}</b></td><td>verification of the command of "
                f'sol {v.uplink_sol}</td><td class="num">—</td><td class="num">—</td>'
                f'<td class="num">{_mm(v.final_error_norm_m)} '
                f"{_verdict(v.final_error_norm_m, result.recorrect_threshold_m)}</td></tr>")
    if not rows:
        return ""
    return ("<h2>At a glance</h2><table class=glance><tr><th>target</th><th>status</th>"
            "<th>correction (mm)</th><th>stated 95 % radius (mm)</th>"
            "<th>final error (mm)<br><span class=muted>measured on verification</span></th>"
            "</tr>" + "".join(rows) + "</table>")


def _pair_card(o: Observation) -> str:
    m = o.measurement
    state = "accepted" if o.accepted else "rejected"
    badge = ('<span class="badge ok">accepted</span>' if o.accepted
             else '<span class="badge bad">rejected</span>')
    picture = ""
    if o.pair.picture:
        picture = (f'<div><img src="{_e(o.pair.picture)}" alt="left and right eye crops of '
                   f'{_e(m.left_product_id)} with the predicted and detected ring">'
                   '<p class="legend"><span class="swatch" style="background:#1e8cff"></span>'
                   "predicted ring and centre (kinematics)"
                   '<span class="swatch" style="background:#28d228"></span>detected ring and '
                   "centre"
                   + ('<span class="swatch" style="background:#e62828"></span>rejected '
                      "detection" if shows_rejected_detection(m) else "")
                   + "</p></div>")
    facts = [
        ("target", o.target_id or "—"),
        ("camera", m.camera), ("sclk", f"{m.sclk_s:.3f} s"),
        ("joints (deg)", _deg(m.joints_rad)),
        ("detected centre L / R (px)", f"{_px(m.left_px)} / {_px(m.right_px)}"),
        ("predicted centre L / R (px)",
         f"{_px(m.predicted_left_px)} / {_px(m.predicted_right_px)}"),
        ("kinematic position (mm)", _vec_mm(m.kinematic_position_m, 1)),
        ("vision position (mm)", _vec_mm(m.vision_position_m, 1)),
        ("correction vector (mm)", _vec_mm(m.correction_m)),
        ("ray gap (mm)", _mm(m.ray_gap_m, 3)),
    ]
    if o.verification is not None:     # first: what a verification pair is for
        facts.insert(0, ("final error (mm)", f"{_mm(o.verification.final_error_norm_m)} "
                         f"(command of sol {o.verification.uplink_sol})"))
    fact_rows = "".join(f"<tr><td class=muted>{_e(k)}</td><td>{_e(v)}</td></tr>"
                        for k, v in facts)
    reasons = ""
    if m.reasons:
        reasons = ("<p><b>Rejected because:</b> " + "; ".join(_e(r) for r in m.reasons)
                   + "</p>")
    return (f'<div class="card {state}"><h3>{_e(m.left_product_id)} / '
            f"{_e(m.right_product_id)} {badge}</h3>{reasons}"
            f'<div class="pair">{picture}<div><table class="facts">{fact_rows}</table></div>'
            f"</div>{_checks_table(m.checks)}</div>")


def render_report(result: SolResult, config: EpecConfig) -> str:
    """The HTML text of a sol's report (see the module docstring)."""
    accepted = sum(1 for o in result.observations if o.accepted)
    total = len(result.observations)
    uplinks = sum(1 for t in result.targets if t.uplink_path)
    ok = result.exit_code == 0
    status = ('<span class="badge ok">all accepted</span>' if ok
              else '<span class="badge warn">needs attention</span>')
    facts = (f"{total} stereo pair{'s' if total != 1 else ''} measured, {accepted} accepted; "
             f"{len(result.targets)} target{'s' if len(result.targets) != 1 else ''}, "
             f"{uplinks} uplink file{'s' if uplinks != 1 else ''}; "
             f"{len(result.problems)} product problem{'s' if len(result.problems) != 1 else ''}"
             f"; mode: {result.mode}.")
    problems = ""
    if result.problems:
        problems = ("<h2>Products not used</h2><ul class=problems>"
                    + "".join(f"<li>{_e(Path(p.path).name)}: {_e(p.reason)}</li>"
                              for p in result.problems) + "</ul>")
    # what stderr said of the sol as a whole: reprocessing, the calibration's age and
    # provenance, the hardware that may have changed since it
    said = [*result.notes, *result.hardware_change_lines()]
    notes = ("<h2>Notes</h2><ul class=problems>"
             + "".join(f"<li>{_e(line)}</li>" for line in said) + "</ul>") if said else ""
    limits = config.checks
    cards = "".join(_pair_card(o) for o in result.observations) or "<p>No stereo pair.</p>"
    body = (
        f"<main><h1>EPEC correction — {_e(result.vehicle)} sol {result.sol} {status}</h1>"
        f"<p class=sub>{_e(facts)} Limits: ray gap {limits.max_ray_gap_m * 1000:g} mm, "
        f"correction {limits.max_correction_m * 1000:g} mm, vicinity "
        f"{limits.vicinity_tolerance_m * 1000:g} mm within "
        f"{limits.vicinity_radius_m * 100:g} cm. Files: <a href=summary.json>summary.json</a>"
        "</p>"
        # the headline first, then a verification sol's final errors (paper Table IV)
        + _headline_section(result) + notes
        + _verifications_section(result) + _targets_section(result) + problems
        + "<h2>Stereo pairs</h2>" + cards + "</main>")
    return (
        "<!DOCTYPE html>\n<html lang=en><head><meta charset=utf-8>"
        f"<title>EPEC {_e(result.vehicle)} sol {result.sol}</title>"
        '<meta name=viewport content="width=device-width, initial-scale=1">'
        f"<style>{_CSS}</style></head><body>{body}</body></html>\n")


def write_report(path: str | Path, result: SolResult, config: EpecConfig) -> Path:
    """Write ``report.html`` atomically (pictures are already beside it)."""
    path = Path(path)
    atomic_write_text(path, render_report(result, config))
    return path
