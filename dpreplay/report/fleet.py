"""The fleet report: one table of dives, population distributions with each
dive's place in them (outliers flagged), and trends over date per vehicle with
their significance. Pure: the fleet table in, HTML text out."""

from __future__ import annotations

import matplotlib.pyplot as plt
import numpy as np
import pandas as pd
from scipy import stats

from dpreplay.report.html import esc, fig_svg, fig_tag, page, table, trace_table
from dpreplay.robust import robust_z

TRENDS = ("metric.sk_r95_m", "metric.heading_error_rms_deg", "metric.depth_error_rms_m", "metric.dvl_availability",
          "metric.saturation_share", "diag.bottom_track.nis_outside_share", "diag.depth.nis_outside_share")
OUTLIER_Z = 3.5  # robust z (median and MAD) beyond which a dive is flagged
MIN_FOR_OUTLIERS = 8  # fewer dives: no outlier is flagged (a median and a MAD of a handful say little)


def trend(days: np.ndarray, y: np.ndarray) -> dict | None:
    """Least-squares line of y over days: slope per 30 days, its standard error and
    the two-sided p-value of no trend (t test, n - 2 degrees of freedom)."""
    ok = np.isfinite(days) & np.isfinite(y)
    if ok.sum() < 4 or np.ptp(days[ok]) == 0 or np.ptp(y[ok]) == 0:  # no spread in time, or a constant: no trend to test
        return None
    r = stats.linregress(days[ok], y[ok])
    return {"n": int(ok.sum()), "slope_per_30_days": float(30 * r.slope), "stderr_per_30_days": float(30 * r.stderr),
            "p_value": float(r.pvalue), "significant": bool(r.pvalue < 0.05)}


def fitted_columns(df: pd.DataFrame) -> list[str]:
    """The fitted values of ``batch --tune`` in the table (not their uncertainties or flags)."""
    return [c for c in df.columns if c.startswith("fit.") and not c.endswith(("_std", "_log10_std", ".converged", ".note"))
            and pd.to_numeric(df[c], errors="coerce").notna().any()]


def dated(df: pd.DataFrame) -> pd.DataFrame:
    """The dives with outputs (done or skipped), with ``days``: their date in days since 1970."""
    ok = df[df["status"].isin(["done", "skipped"])].copy()
    ok["days"] = (pd.to_datetime(ok["date"], errors="coerce") - pd.Timestamp("1970-01-01")).dt.days
    return ok


def fleet_trends(df: pd.DataFrame, columns=None) -> list[dict]:
    """Trends of ``columns`` (default: ``TRENDS`` and the fitted values) over the
    dives' dates, per vehicle (done or skipped dives)."""
    columns = tuple(TRENDS) + tuple(fitted_columns(df)) if columns is None else columns
    if "date" not in df or df["date"].isna().all():
        return []
    ok = dated(df)
    out = []
    for veh, g in ok.groupby(ok["vehicle"].fillna("(no vehicle)")):
        for c in columns:
            if c in g:
                t = trend(g["days"].to_numpy(float), pd.to_numeric(g[c], errors="coerce").to_numpy(float))
                if t:
                    out.append({"vehicle": veh, "quantity": c, **t})
    return out


def line_fit(days: np.ndarray, y: np.ndarray, level: float = 0.95):
    """The least-squares line of y over days (scipy's linregress, as ``trend``) as a
    function of the day: (line, lower, upper), the ``level`` confidence band of the
    mean response, t(n - 2) s sqrt(1/n + (x - x_bar)^2 / Sxx)."""
    ok = np.isfinite(days) & np.isfinite(y)
    x, yy = days[ok], y[ok]
    n = len(x)
    r = stats.linregress(x, yy)
    s = np.sqrt(np.sum((yy - (r.intercept + r.slope * x)) ** 2) / (n - 2))
    tq, xbar, sxx = stats.t.ppf(0.5 + level / 2, n - 2), x.mean(), np.sum((x - x.mean()) ** 2)

    def at(d):
        line = r.intercept + r.slope * np.asarray(d, float)
        half = tq * s * np.sqrt(1 / n + (d - xbar) ** 2 / sxx)
        return line, line - half, line + half
    return at


def line_band(days: np.ndarray, y: np.ndarray, at: np.ndarray, level: float = 0.95):
    """``line_fit`` evaluated at ``at``."""
    return line_fit(days, y, level)(at)


def _trend_figure(ok: pd.DataFrame, c: str, found: dict):
    """One quantity over date: each dive a marker, per vehicle the fitted line and
    its 95 % band, the slope and p in the legend; a dive whose residual from its
    vehicle's line (or its value, without a line) is beyond ``OUTLIER_Z`` robust z
    is named (a trend is not an outlier)."""
    fig, ax = plt.subplots(figsize=(9, 2.8))
    for veh, g in ok.groupby(ok["vehicle"].fillna("(no vehicle)")):
        y = pd.to_numeric(g[c], errors="coerce").to_numpy(float)
        d = g["days"].to_numpy(float)
        when = pd.to_datetime(g["date"], errors="coerce")
        pages = g["report"] if "report" in g else pd.Series("report.html", index=g.index)
        urls = [f"{i}/{p}" if isinstance(p, str) else None for i, p in zip(g["id"], pages)]
        pts = ax.scatter(when, y, s=16, label=f"{veh}: dives (each links to its report)", urls=urls)
        t = found.get(veh)
        resid = y
        if t is not None:
            at = np.linspace(np.nanmin(d), np.nanmax(d), 50)
            fit = line_fit(d, y)
            line, lo, hi = fit(at)
            dates = pd.Timestamp("1970-01-01") + pd.to_timedelta(at, unit="D")
            ax.plot(dates, line, "-", color=pts.get_facecolor()[0], lw=1,
                    label=f"{veh}: {t['slope_per_30_days']:+.3g} / 30 days, p {t['p_value']:.2g}")
            ax.fill_between(dates, lo, hi, color=pts.get_facecolor()[0], alpha=0.15)
            resid = y - fit(d)[0]
        z = robust_z(resid)
        for w, v, dive, zz in zip(when, y, g["id"], z):
            if len(g) >= MIN_FOR_OUTLIERS and abs(zz) > OUTLIER_Z:
                ax.annotate(str(dive), (w, v), textcoords="offset points", xytext=(4, 4), fontsize=7, color="r")
    ax.set_ylabel(c, fontsize=8)
    ax.set_xlabel("dive date")
    ax.legend(loc="upper left", bbox_to_anchor=(1.01, 1.0), fontsize=7, borderaxespad=0.0)
    fig.autofmt_xdate()
    fig.tight_layout()
    return fig


def _dist_figure(df: pd.DataFrame, c: str):
    x = pd.to_numeric(df[c], errors="coerce").to_numpy(float)
    z = robust_z(x)
    fig, ax = plt.subplots(figsize=(9, 2.4))
    ok = np.isfinite(x)
    ax.hist(x[ok], bins=min(30, max(5, ok.sum() // 3)), color="0.75")
    out = ok & (np.abs(z) > OUTLIER_Z) & (ok.sum() >= MIN_FOR_OUTLIERS)
    for v, dive in zip(x[out], df["id"].to_numpy()[out]):
        ax.axvline(v, color="r", lw=0.8)
        ax.annotate(str(dive), (v, 1.0), xycoords=("data", "axes fraction"), xytext=(2, -10),
                    textcoords="offset points", fontsize=7, color="r", rotation=90, va="top")
    ax.set_xlabel(c)
    ax.set_ylabel("dives")
    ax.yaxis.set_major_locator(plt.MaxNLocator(integer=True))  # a count of dives: no ticks at half a dive
    fig.tight_layout()
    return fig


def fleet_html(df: pd.DataFrame, trends: list[dict], trace=()) -> str:
    """``trace``: the traceability rows (``provenance``) printed first."""
    n = len(df)
    st = df["status"].value_counts().to_dict()
    body = [trace_table(trace)] if trace else []
    body += [f"<p>{n} dives: {st.get('done', 0)} done, {st.get('skipped', 0)} up to date (skipped), "
            f"{st.get('failed', 0)} failed.</p>"]
    fails = df[df["status"] == "failed"]
    if len(fails):
        body.append("<h2>Failed dives</h2>" + table([(r.id, r.stage, r.error) for r in fails.itertuples()],
                                                    ["dive", "stage", "error"]))
    body.append("<h2>Trends over date</h2><p>Least-squares slope per 30 days per vehicle; significant: two-sided "
                "p < 0.05 (t test). Fouling shows as damping (fit.damping.scale: the fitted quadratic damping per "
                "the vehicle file's) or station-keeping footprint rising over months, a failing thruster as "
                "thrust gain (fit.thrust_gain) dropping and saturation rising.</p>")
    if trends:
        ok = dated(df)
        for c in dict.fromkeys(t["quantity"] for t in trends):
            found = {t["vehicle"]: t for t in trends if t["quantity"] == c}
            body.append(fig_svg(_trend_figure(ok, c, found), f"{c} over date: dives, the least-squares line per "
                                "vehicle and its 95 % confidence band; outliers named; a dive's point opens its report"))
        body.append(table([(t["vehicle"], t["quantity"], t["n"], t["slope_per_30_days"], t["stderr_per_30_days"],
                            t["p_value"], "yes" if t["significant"] else "no") for t in trends],
                          ["vehicle", "quantity", "dives", "slope / 30 days", "std. error", "p", "significant"]))
    else:
        body.append("<p>n/a: fewer than four dated dives per vehicle.</p>")
    good = df[df["status"].isin(["done", "skipped"])]
    body.append("<h2>Distributions</h2><p>Red lines: dives further than a robust z of "
                f"{OUTLIER_Z:g} (median and MAD) from the fleet's median (with {MIN_FOR_OUTLIERS} dives or more).</p>")
    constant = []
    for c in tuple(TRENDS) + tuple(fitted_columns(good)):
        x = pd.to_numeric(good[c], errors="coerce").dropna() if c in good else pd.Series(dtype=float)
        if len(x) >= 3 and x.nunique() == 1:  # nothing to draw: one value in every dive
            constant.append(f"{esc(c)} = {x.iloc[0]:g}")
        elif len(x) >= 3:
            body.append(fig_tag(_dist_figure(good, c), c))
    if constant:
        body.append("<p>The same in every dive (not drawn): " + ", ".join(constant) + ".</p>")
    rows = []
    for r in df.itertuples():
        rep = getattr(r, "report", "report.html")  # batch --no-reports: none to link
        link = (f'<a href="{esc(r.id)}/{esc(rep)}">{esc(r.id)}</a>' if r.status != "failed" and isinstance(rep, str)
                else esc(r.id))
        rows.append((link, *("-" if pd.isna(v) else v for v in (r.date, r.vehicle, r.test, r.verdict, r.status))))
    body.append("<h2>Dives</h2>" + table(rows, ["dive", "date", "vehicle", "test", "verdict", "status"], level_col=4,
                                         html_col=0))
    return page("dpreplay fleet", body)
