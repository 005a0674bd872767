"""Self-contained HTML report of ``insproc diagnose``: verdict table, then plots (matplotlib,
Agg, PNGs embedded as base64) of the trajectory, sigmas, NIS, innovation autocorrelation,
biases, forward vs smoothed separation and the differences to the onboard estimator."""

from __future__ import annotations

import base64
import html
import io
from pathlib import Path

import numpy as np
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .. import __version__
from ..chisquare import chi2
from ..diagnostics import (
    DEG_H,
    autocorrelation,
    reference_differences,
    separation_series,
    whiten,
    whiteness_lags,
)
from ..fileio import atomic_file
from ..log import Trajectory
from ..nav.earth import lla_to_ned
from ..solution import RunResult

#: at most this many points per plotted line (plots of hour-long 100 Hz runs stay fast)
MAX_POINTS = 2000
COLORS = {"forward": "tab:blue", "smoothed": "tab:orange", "reference": "tab:green",
          "truth": "black"}
VERDICT_COLORS = {"pass": "#c8e6c9", "warn": "#ffe082", "fail": "#ef9a9a"}


def _every(n: int) -> slice:
    return slice(None, None, max(1, n // MAX_POINTS))


def _png(fig: Figure) -> str:
    FigureCanvasAgg(fig)
    buf = io.BytesIO()
    fig.savefig(buf, format="png", dpi=80)
    return base64.b64encode(buf.getvalue()).decode("ascii")


def _fig(rows=1, cols=1, height=3.2, sharex=True):
    fig = Figure(figsize=(10, height * rows), layout="constrained")
    axes = fig.subplots(rows, cols, sharex=sharex, squeeze=False)
    return fig, axes.ravel()


def _time_label(t0: float) -> str:
    return "time [s]" if t0 == 0 else f"time since {t0:.3f} s [s]"


def _solutions(result: RunResult):
    return [s for s in (result.forward, result.smoothed) if s is not None]


def plot_trajectory(result, reference, truth) -> Figure:
    fig, (ax,) = _fig(height=6.0)
    origin = result.best.lla[0]
    for sol in _solutions(result):
        ned = lla_to_ned(sol.lla[_every(len(sol))], origin)
        ax.plot(ned[:, 1], ned[:, 0], color=COLORS[sol.label], lw=1, label=sol.label)
    for traj, key in ((reference, "reference"), (truth, "truth")):
        if traj is not None and traj.lla is not None:
            lla = traj.lla[_every(len(traj))].copy()
            lla[~np.isfinite(lla[:, 2]), 2] = origin[2]  # a truth without height: still plot
            ned = lla_to_ned(lla, origin)
            ax.plot(ned[:, 1], ned[:, 0], color=COLORS[key], lw=1, ls="--",
                    label=f"{key} ({traj.name})")
    ax.plot([0], [0], "k^", label="start")
    ax.set_xlabel("east [m]")
    ax.set_ylabel("north [m]")
    ax.set_aspect("equal", adjustable="datalim")
    ax.grid(alpha=0.3)
    ax.legend(loc="best", fontsize=8)
    ax.set_title("trajectory on the local north/east plane")
    return fig


def plot_sigmas(result, t0=0.0) -> Figure:
    fig, axes = _fig(3)
    parts = [("position", "pos_sigma_ned", 1.0, "m", "NED"), ("velocity", "vel_sigma_ned", 1.0,
             "m/s", "NED"), ("attitude", "euler_sigma", np.degrees(1.0), "deg", "RPY")]
    for ax, (name, attr, scale, unit, axes_names) in zip(axes, parts):
        for sol in _solutions(result):
            sl = _every(len(sol))
            sig = getattr(sol, attr)[sl] * scale
            ls = "-" if sol.label == "forward" else "--"
            for i, (c, color) in enumerate(zip(axes_names, ("tab:red", "tab:green",
                                                             "tab:blue"))):
                ax.plot(sol.time_s[sl] - t0, sig[:, i], color=color, ls=ls, lw=1,
                        label=f"{c} {sol.label}")
        ax.set_yscale("log")
        ax.set_ylabel(f"{name} 1-sigma [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=2, loc="upper right")
    axes[-1].set_xlabel(_time_label(t0))
    axes[0].set_title("1-sigma uncertainty (solid forward, dashed smoothed)")
    return fig


def plot_nis(rec, cons: dict, t0=0.0) -> Figure:
    fig, (ax,) = _fig(height=3.6)
    acc = np.asarray(rec.accepted, dtype=bool)
    sl = _every(len(rec))
    t, nis, a = rec.time_s[sl] - t0, np.asarray(rec.nis)[sl], acc[sl]
    ax.plot(t[a], nis[a], ".", ms=2, color="tab:blue", label="NIS (accepted)")
    if (~a).any():
        ax.plot(t[~a], nis[~a], "x", ms=5, color="tab:red", label="gated out")
    lo, hi = chi2.ppf([0.025, 0.975], rec.dim)
    ax.axhline(hi, color="k", ls="--", lw=0.8, label=f"95% band chi2({rec.dim})")
    ax.axhline(lo, color="k", ls="--", lw=0.8)
    ax.axhline(rec.dim, color="k", lw=0.8, alpha=0.5)
    win = cons.get("nis_windows")
    if win and win["time_s"]:
        ax.plot(np.asarray(win["time_s"]) - t0, win["mean"], "-o", ms=3, color="tab:orange",
                label=f"mean of {win['window_samples']} updates")
        ax.axhspan(*win["band_95"], color="tab:orange", alpha=0.15, label="window mean 95% band")
    ax.set_yscale("log")
    ax.set_xlabel(_time_label(t0))
    ax.set_ylabel("NIS")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, loc="upper right")
    ax.set_title(f"{rec.name}: normalized innovation squared")
    return fig


def plot_autocorrelation(rec) -> Figure:
    fig, (ax,) = _fig(height=3.0)
    acc = np.asarray(rec.accepted, dtype=bool)
    n = int(acc.sum())
    e = whiten(rec, acc)
    lags = whiteness_lags(n)
    k = np.arange(1, lags + 1)
    width = 0.8 / max(1, rec.dim)
    for i, comp in enumerate(rec.components):
        ax.bar(k + (i - (rec.dim - 1) / 2) * width, autocorrelation(e[:, i], lags), width,
               label=comp)
    band = 1.96 / np.sqrt(max(n, 1))
    ax.axhspan(-band, band, color="grey", alpha=0.25, label="+-1.96/sqrt(N)")
    ax.axhline(0, color="k", lw=0.5)
    ax.set_xlabel("lag [updates]")
    ax.set_ylabel("autocorrelation")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=7, ncol=4, loc="upper right")
    ax.set_title(f"{rec.name}: autocorrelation of whitened innovations (N={n})")
    return fig


def plot_biases(result, t0=0.0) -> Figure:
    fig, axes = _fig(3, 2, height=2.4)
    for col, (attr, scale, unit) in enumerate((("accel_bias", 1.0, "m/s^2"),
                                               ("gyro_bias", DEG_H, "deg/h"))):
        for row, ax_name in enumerate("xyz"):
            ax = axes[row * 2 + col]
            for sol in _solutions(result):
                sl = _every(len(sol))
                b = getattr(sol, attr)[sl, row] * scale
                s = getattr(sol, attr + "_sigma")[sl, row] * scale
                c = COLORS[sol.label]
                ax.plot(sol.time_s[sl] - t0, b, color=c, lw=1, label=sol.label)
                ax.fill_between(sol.time_s[sl] - t0, b - s, b + s, color=c, alpha=0.2)
            ax.set_ylabel(f"{attr.split('_')[0]} {ax_name} [{unit}]", fontsize=8)
            ax.grid(alpha=0.3)
    axes[0].legend(fontsize=7)
    axes[0].set_title("accelerometer bias +-1 sigma")
    axes[1].set_title("gyro bias +-1 sigma")
    axes[-1].set_xlabel(_time_label(t0))
    axes[-2].set_xlabel(_time_label(t0))
    return fig


def plot_separation(result, t0=0.0) -> Figure | None:
    ser = separation_series(result)
    if ser is None:
        return None
    fig, axes = _fig(3)
    t = ser["time_s"] - t0
    sl = _every(len(t))
    for ax, (g, names) in zip(axes, (("position", "NED"), ("velocity", "NED"),
                                     ("attitude", "RPY"))):
        z = ser[g]["normalized"][sl]
        for i, c in enumerate(names):
            ax.plot(t[sl], z[:, i], lw=0.8, label=c)
        for y in (-3, 3):
            ax.axhline(y, color="k", ls="--", lw=0.8)
        ax.set_ylabel(f"{g} [sigma]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3, loc="upper right")
    axes[0].set_title("forward - smoothed, in sigmas of the smoother correction "
                      "sqrt(sigma_f^2 - sigma_s^2)")
    axes[-1].set_xlabel(_time_label(t0))
    return fig


def plot_differences(result, traj: Trajectory, kind: str, t0=0.0) -> Figure | None:
    dd = reference_differences(result.best, traj)
    if dd is None:
        return None
    parts = [(k, u, s) for k, u, s in (("position", "m", 1.0), ("velocity", "m/s", 1.0),
                                       ("attitude", "deg", np.degrees(1.0)))
             if dd[k] is not None]
    if not parts:
        return None
    sig_key = {"position": "pos_sigma", "velocity": "vel_sigma", "attitude": "att_sigma"}
    fig, axes = _fig(len(parts))
    t = dd["time_s"] - t0
    sl = _every(len(t))
    for ax, (k, unit, scale) in zip(axes, parts):
        d = dd[k][sl] * scale
        s = dd[sig_key[k]][sl] * scale
        names = ("roll", "pitch", "yaw") if k == "attitude" else ("north", "east", "down")
        for i, (c, color) in enumerate(zip(names, ("tab:red", "tab:green", "tab:blue"))):
            ax.plot(t[sl], d[:, i], lw=0.8, color=color, label=c)
            ax.plot(t[sl], 3 * s[:, i], lw=0.5, ls=":", color=color)
            ax.plot(t[sl], -3 * s[:, i], lw=0.5, ls=":", color=color)
        ax.set_ylabel(f"{k} [{unit}]")
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7, ncol=3, loc="upper right")
    axes[0].set_title(f"{result.best.label} - {kind} ({traj.name}); dotted: our +-3 sigma")
    axes[-1].set_xlabel(_time_label(t0))
    return fig


def report_plots(result: RunResult, diagnosis: dict, reference: Trajectory | None = None,
                 truth: Trajectory | None = None) -> list[tuple[str, str, str]]:
    """(plot id, title, base64 PNG) of every plot, in report order."""
    plots = []
    # log clocks may be UNIX or GPS time: plot seconds since the first epoch, unless the log
    # clock already starts near zero (boot time), which readers' users recognise
    t0 = float(result.best.time_s[0]) if len(result.best) else 0.0
    t0 = 0.0 if abs(t0) < 1e5 else t0

    def add(pid, title, fig):
        if fig is not None:
            plots.append((pid, title, _png(fig)))

    add("trajectory", "Trajectory", plot_trajectory(result, reference, truth))
    add("sigmas", "Position, velocity and attitude sigmas", plot_sigmas(result, t0))
    for name, rec in result.innovations.items():
        cons = diagnosis["consistency"].get(name, {})
        add(f"nis-{name}", f"NIS: {name}", plot_nis(rec, cons, t0))
        if int(np.sum(rec.accepted)) >= 10:
            add(f"autocorrelation-{name}", f"Innovation autocorrelation: {name}",
                plot_autocorrelation(rec))
    add("biases", "Bias estimates", plot_biases(result, t0))
    add("separation", "Forward vs smoothed", plot_separation(result, t0))
    if reference is not None:
        add("reference", f"Against the onboard estimator ({reference.name})",
            plot_differences(result, reference, "onboard", t0))
    if truth is not None:
        add("truth", "Against truth", plot_differences(result, truth, "truth", t0))
    return plots


def _verdict_table(diagnosis: dict) -> str:
    rows = []
    for c in diagnosis["checks"]:
        color = VERDICT_COLORS[c["verdict"]]
        rows.append(
            f"<tr><td>{html.escape(c['section'])}</td><td>{html.escape(c['name'])}</td>"
            f"<td style=\"background:{color}\"><b>{c['verdict'].upper()}</b></td>"
            f"<td>{html.escape(str(c['value']))} {html.escape(c.get('unit', ''))}</td>"
            f"<td>{html.escape(c['detail'])}</td>"
            f"<td class=\"thr\">{html.escape(c['threshold'])}</td></tr>")
    return ("<table><tr><th>section</th><th>check</th><th>verdict</th><th>value</th>"
            "<th>detail</th><th>threshold</th></tr>" + "".join(rows) + "</table>")


def _outage_table(diagnosis: dict) -> str:
    go = diagnosis.get("gnss_outages") or {}
    if not go.get("outages"):
        return ""
    rows = "".join(
        f"<tr><td>{o['start_s']}</td><td>{o['end_s']}</td><td>{o['length_s']}</td>"
        f"<td>{o['sigma_h_start_m']}</td><td>{o['sigma_h_peak_m']}</td></tr>"
        for o in go["outages"])
    table = ("<h2>GNSS outages</h2><table><tr><th>start [s]</th><th>end [s]</th>"
             "<th>length [s]</th><th>horizontal sigma at start [m]</th>"
             "<th>peak [m]</th></tr>" + rows + "</table>")
    drift = [r for r in go.get("simulated") or [] if r.get("samples")]
    if drift:
        def cells(r, label):
            e = r.get(label)
            return ("<td></td>" * 3 if e is None else
                    f"<td>{e['horizontal_max_m']:.2f}</td><td>{e['horizontal_end_m']:.2f}</td>"
                    f"<td>{e['vertical_max_m']:.2f}</td>")
        table += ("<h3>Drift inside the withheld windows (--gnss-outage)</h3><table><tr>"
                  "<th>start [s]</th><th>length [s]</th><th>reference</th>"
                  "<th>forward max [m]</th><th>forward end [m]</th><th>forward vertical max [m]"
                  "</th><th>smoothed max [m]</th><th>smoothed end [m]</th>"
                  "<th>smoothed vertical max [m]</th></tr>" + "".join(
                      f"<tr><td>{r['start_s']:.1f}</td><td>{r['duration_s']:.1f}</td>"
                      f"<td>{html.escape(r['reference'])}</td>{cells(r, 'forward')}"
                      f"{cells(r, 'smoothed')}</tr>" for r in drift) + "</table>")
    return table


def _outlier_table(diagnosis: dict) -> str:
    parts = []
    for name, cons in diagnosis["consistency"].items():
        out = cons["outliers"]
        if not out["count"]:
            continue
        rows = "".join(f"<tr><td>{o['time_s']}</td><td>{o['nis']}</td>"
                       f"<td>{html.escape(str(o['innovation']))}</td></tr>"
                       for o in out["listed"])
        more = (f"<p>{out['count'] - len(out['listed'])} more not listed.</p>"
                if out["count"] > len(out["listed"]) else "")
        parts.append(f"<h3>{html.escape(name)}: {out['count']} gated</h3><table><tr>"
                     f"<th>time [s]</th><th>NIS</th><th>innovation [{html.escape(out['unit'])}]"
                     f"</th></tr>{rows}</table>{more}")
    return ("<h2>Gated outliers</h2>" + "".join(parts)) if parts else ""


_CSS = """body{font-family:sans-serif;margin:2em;max-width:1100px}
table{border-collapse:collapse;font-size:13px;margin-bottom:1em}
td,th{border:1px solid #bbb;padding:3px 6px;vertical-align:top}
th{background:#eee}td.thr{color:#555;font-size:11px}img{max-width:100%}
.overall{font-size:20px;padding:6px 12px;display:inline-block}"""


def render_report(result: RunResult, diagnosis: dict, reference: Trajectory | None = None,
                  truth: Trajectory | None = None, title: str = "insproc diagnosis") -> str:
    """The report as one HTML string (no external resources)."""
    plots = report_plots(result, diagnosis, reference, truth)
    s = diagnosis["solution"]
    c = diagnosis["counts"]
    body = [
        f"<h1>{html.escape(title)}</h1>",
        f"<p>insproc {__version__}; {s['epochs']} epochs from {s['start_s']} to {s['end_s']} s; "
        f"{'forward filter and RTS smoother' if s['smoothed'] else 'forward filter only'}.</p>",
        *([f"<p class=\"headline\"><b>{html.escape(diagnosis['headline']['text'])}</b></p>"]
          if diagnosis.get("headline") else []),
        f"<div class=\"overall\" style=\"background:{VERDICT_COLORS[diagnosis['verdict']]}\">"
        f"overall: <b>{diagnosis['verdict'].upper()}</b> ({c['pass']} pass, {c['warn']} warn, "
        f"{c['fail']} fail)</div>",
        "<h2>Verdicts</h2>", _verdict_table(diagnosis),
    ]
    if diagnosis.get("warnings"):
        body.append("<h2>Warnings</h2><ul>" + "".join(
            f"<li>{html.escape(w)}</li>" for w in diagnosis["warnings"]) + "</ul>")
    # plots before the long tables: they are what a reader looks at first
    body.append("<h2>Plots</h2>")
    for pid, ptitle, b64 in plots:
        body.append(f"<h3 id=\"{pid}\">{html.escape(ptitle)}</h3>"
                    f"<img data-plot=\"{pid}\" alt=\"{html.escape(ptitle)}\" "
                    f"src=\"data:image/png;base64,{b64}\">")
    body.append(_outage_table(diagnosis))
    outliers = _outlier_table(diagnosis)
    if outliers:
        # one row per gated update can run to hundreds: folded until asked for
        body.append("<details><summary>Gated outliers (every update the gate rejected)"
                    "</summary>" + outliers + "</details>")
    return ("<!DOCTYPE html><html><head><meta charset=\"utf-8\">"
            f"<title>{html.escape(title)}</title><style>{_CSS}</style></head><body>"
            + "\n".join(body) + "</body></html>\n")


def write_report(result: RunResult, diagnosis: dict, path: str | Path,
                 reference: Trajectory | None = None, truth: Trajectory | None = None,
                 title: str = "insproc diagnosis") -> Path:
    """Write the HTML report atomically; return its path."""
    text = render_report(result, diagnosis, reference, truth, title)
    with atomic_file(path) as tmp:
        tmp.write_text(text, encoding="utf-8")
    return Path(path)
