"""``calibration.html`` beside an ``epec-calibration/1`` file (``epec-calibrate``, SPEC §8).

For the person who decides whether a calibration may be used: whether it is usable and why
not, the residuals per sol before (nominal models) and after (fit, held out), each fitted
parameter with its 1-sigma against its prior, the directions the data do not determine,
and the held-out position errors. Pictures are PNGs beside the page (matplotlib, Agg);
numbers are in mm, degrees and pixels, for people.
"""

from __future__ import annotations

import html
from pathlib import Path
from typing import Any

import numpy as np

from epec_ground.base.fileio import atomic_write_text
from epec_ground.report.html import _CSS
from epec_ground.report.mpl import agg_pyplot
from epec_ground.report.plots import save_figure


def _e(text) -> str:
    return html.escape(str(text), quote=True)


def _human(name: str, value: float | None) -> tuple[str, str]:
    """(text, unit) of a parameter value for people: mm, deg, px or %."""
    if value is None or not np.isfinite(value):
        return "—", ""
    if name.endswith("_m") or "_m[" in name:
        return f"{value * 1e3:.3f}", "mm"
    if name.endswith("_rad") or "_rad[" in name:
        return f"{np.degrees(value):.4f}", "deg"
    if name.endswith("_px"):
        return f"{value:.3f}", "px"
    return f"{value * 100:.1f}", "%"


def _fmt(value, scale: float = 1.0, digits: int = 3) -> str:
    if value is None or not np.isfinite(value):
        return "—"
    return f"{value * scale:.{digits}f}"


def _plot_residuals(doc: dict, path: Path) -> None:
    plt = agg_pyplot()

    per_sol = doc["residuals"]["per_sol"]
    fig, (ax_px, ax_mm) = plt.subplots(1, 2, figsize=(11, 3.8))
    if per_sol:
        sols = [row["sol"] for row in per_sol]
        x = np.arange(len(sols))
        ax_px.bar(x - 0.2, [row["nominal_rms_px"] for row in per_sol], 0.4,
                  label="nominal models", color="#c9553d")
        ax_px.bar(x + 0.2, [row["rms_px"] for row in per_sol], 0.4,
                  label="calibrated, held out", color="#2f7fbf")
        ax_px.set_xticks(x, [str(s) for s in sols], rotation=90 if len(sols) > 12 else 0)
        if any(row["nominal_rms_px"] > 0 for row in per_sol):
            ax_px.set_yscale("log")
        ax_mm.bar(x - 0.2, [1e3 * (row["nominal_error_m"] or np.nan) for row in per_sol], 0.4,
                  label="nominal models", color="#c9553d")
        ax_mm.bar(x + 0.2, [1e3 * (row["error_m"] or np.nan) for row in per_sol], 0.4,
                  label="calibrated, held out", color="#2f7fbf")
        ax_mm.set_xticks(x, [str(s) for s in sols], rotation=90 if len(sols) > 12 else 0)
        if any((row["nominal_error_m"] or 0) > 0 for row in per_sol):
            ax_mm.set_yscale("log")
    fit_px = doc["residuals"]["fit_rms_px"]
    ax_px.axhline(fit_px, color="#2f9e55", lw=1.2, ls="--", label=f"fit {fit_px:.3f} px")
    ax_px.set_title("ring centre residual per sol (RMS, px)")
    ax_px.set_xlabel("sol")
    ax_mm.set_title("|kinematic - vision| per sol (mean, mm)")
    ax_mm.set_xlabel("sol")
    for ax in (ax_px, ax_mm):
        if not per_sol:      # one sol: nothing held out (a legend of nothing warns)
            ax.text(0.5, 0.5, "no held-out validation (fewer than two sols)", ha="center",
                    va="center", transform=ax.transAxes, color="0.4")
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=8)
    fig.tight_layout()
    save_figure(fig, path)


def _plot_parameters(doc: dict, path: Path) -> None:
    plt = agg_pyplot()

    params = [p for p in doc["parameters"] if p["free"]]
    y = np.arange(len(params))[::-1]
    fig, ax = plt.subplots(figsize=(8, 0.2 * len(params) + 1.2))
    delta = np.array([p["delta"] / p["prior_sigma"] for p in params])
    sigma = np.array([p["sigma"] / p["prior_sigma"] for p in params])
    determined = np.array([p["determined"] for p in params], dtype=bool)
    ax.axvspan(-1, 1, color="#eef1f4", zorder=0, label="prior 1-sigma")
    for mask, color in ((determined, "#2f7fbf"), (~determined, "#9aa3ad")):
        if mask.any():
            ax.errorbar(delta[mask], y[mask], xerr=sigma[mask], fmt="o", ms=3.5, color=color,
                        elinewidth=1.5, capsize=2)
    ax.set_yticks(y, [p["name"] for p in params], fontsize=7)
    ax.axvline(0, color="#1d232b", lw=0.8)
    ax.set_xlabel("fitted delta ± 1-sigma, in prior sigmas (grey: not determined by the data)")
    ax.set_title("calibration parameters")
    fig.tight_layout()
    save_figure(fig, path)


def camera_words(nominal: dict) -> str:
    """``"FRONT_HAZCAM: left unit 120, right unit 121"``: the camera and units a
    calibration was fitted on (SPEC §8), as its file records them; "" when it records
    neither."""
    units = [f"{eye} unit {', '.join(nominal[eye]['serial_numbers'])}"
             for eye in ("left", "right") if nominal[eye].get("serial_numbers")]
    camera = nominal.get("camera")
    if not units:
        return camera or ""
    return f"{camera}: {', '.join(units)}" if camera else ", ".join(units)


def render_calibration_page(doc: dict, file_name: str, pictures: dict[str, str]) -> str:
    """The page's HTML for a calibration file's mapping ``doc``."""
    usable = doc["usable"]
    res, ident = doc["residuals"], doc["identifiability"]
    badge = ('<span class="badge ok">USABLE</span>' if usable
             else '<span class="badge bad">NOT USABLE</span>')
    reasons = "".join(f"<li>{_e(r)}</li>" for r in doc["reasons"])
    facts = [
        ("calibration id", f"<code>{_e(doc['id'])}</code>"),
        ("file", f"<code>{_e(file_name)}</code>"),
        ("vehicle", _e(doc["vehicle"])),
        ("sols", _e(f"{doc['sols'][0]}-{doc['sols'][-1]} ({len(doc['sols'])} sols)")
         if doc["sols"] else "—"),
        ("observations", _e(doc["observations"])),
        *([("camera and units (the labels')", _e(camera_words(doc["nominal"])))]
          if camera_words(doc["nominal"]) else []),
        ("gauge", _e(doc["priors"]["gauge"])),
        ("condition number (excited directions)", _fmt(ident["condition_number"], 1, 1)),
        ("excited / free directions",
         _e(f"{ident['excited_directions']} / {ident['free_parameters']}")),
    ]
    rows = [
        ("pixel RMS (both eyes, px)", _fmt(res["nominal_rms_px"]), _fmt(res["fit_rms_px"]),
         _fmt(res["heldout_nominal_rms_px"]), _fmt(res["heldout_rms_px"])),
        ("|kinematic - vision| mean (mm)", _fmt(res["nominal_error_m"], 1e3, 2),
         _fmt(res["fit_error_m"], 1e3, 2), _fmt(res["heldout_nominal_error_m"], 1e3, 2),
         _fmt(res["heldout_error_m"], 1e3, 2)),
    ]
    params = []
    for p in doc["parameters"]:
        if not p["free"]:
            continue
        value, unit = _human(p["name"], p["delta"])
        sigma, _u = _human(p["name"], p["sigma"])
        prior, _u = _human(p["name"], p["prior_sigma"])
        cls = "" if p["determined"] else ' class="muted"'
        params.append(f"<tr{cls}><td><code>{_e(p['name'])}</code></td>"
                      f"<td class=num>{value}</td><td class=num>{sigma}</td>"
                      f"<td class=num>{prior}</td><td>{unit}</td>"
                      f"<td>{'yes' if p['determined'] else 'no'}</td></tr>")
    held = [p["name"] for p in doc["parameters"] if not p["free"]]
    weak = "".join(
        f"<tr><td class=num>{w['singular_value']:.3g}</td><td>"
        + ", ".join(f"<code>{_e(p['name'])}</code> {p['weight']:+.2f}"
                    for p in w["parameters"])
        + "</td></tr>" for w in ident["weak_directions"])
    pictures_html = "".join(f'<p><img src="{_e(src)}" alt="{_e(alt)}" style="max-width:100%">'
                            f"</p>" for alt, src in pictures.items())
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><title>{_e(doc['id'])}</title>
<style>{_CSS}</style></head><body><main>
<h1>In-situ calibration {badge}</h1>
<p class="sub">{_e(doc['vehicle'])}: arm and stereo cameras fitted to every accepted ring
detection of the history (SPEC §8).</p>
<table class="facts">{''.join(f'<tr><td>{k}</td><td>{v}</td></tr>' for k, v in facts)}</table>
{f'<h2>Why it is not usable</h2><ul>{reasons}</ul>' if reasons else ''}
<h2>Residuals</h2>
<table><tr><th></th><th>nominal, all</th><th>calibrated fit</th><th>nominal, held out</th>
<th>calibrated, held out</th></tr>
{''.join('<tr><td>' + r[0] + '</td>' + ''.join(f'<td class=num>{c}</td>' for c in r[1:])
         + '</tr>' for r in rows)}
</table>
<p class="legend">Held out: leave-one-sol-out, each sol predicted by a calibration fitted
without it; these figures decide whether the calibration is usable.</p>
{pictures_html}
<h2>Parameters</h2>
<div class="scroll"><table><tr><th>parameter</th><th>delta</th><th>1-sigma</th>
<th>prior 1-sigma</th><th>unit</th><th>determined</th></tr>{''.join(params)}</table></div>
<p class="legend">Held fixed (gauge): {', '.join(f'<code>{_e(n)}</code>' for n in held)}.</p>
<h2>Directions the data do not determine</h2>
<p class="legend">Singular value of the data alone, in prior units (below
<code>calibration.min_singular_value</code> the prior decides), with the parameter weights
of each direction; these directions stay at their prior.</p>
<table><tr><th>singular value</th><th>direction</th></tr>{weak}</table>
</main></body></html>
"""


def write_calibration_report(out_dir: str | Path, doc: dict[str, Any], file_name: str,
                             stem: str) -> Path:
    """``calibration.html`` and its pictures (``<stem>_residuals.png``,
    ``<stem>_parameters.png``) into ``out_dir``; returns the page's path."""
    out_dir = Path(out_dir)
    residuals, parameters = f"{stem}_residuals.png", f"{stem}_parameters.png"
    _plot_residuals(doc, out_dir / residuals)
    _plot_parameters(doc, out_dir / parameters)
    page = out_dir / "calibration.html"
    atomic_write_text(page, render_calibration_page(
        doc, file_name, {"residuals per sol": residuals, "parameters": parameters}))
    return page


__all__ = ["camera_words", "render_calibration_page", "write_calibration_report"]
