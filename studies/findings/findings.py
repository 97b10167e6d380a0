"""Part 2 of the reproduction (issue 16): the paper's ten findings, measured with seeds.

    python studies/findings/findings.py collect OUT   # copy the small files into results/
    python studies/findings/findings.py table         # the findings table (markdown)
    python studies/findings/findings.py points        # one line per study point
    python studies/findings/findings.py figures       # the paper's figures into figures/

`collect` copies, for every member of the sweeps in OUT (as `run.sh` lays them out), its
`config.toml`, `summary.json`, `analysis.json` and `timeseries.csv` into
`results/SWEEP/scan_NNN/MEMBER/`; a time series longer than `MAX_ROWS` rows is thinned to
every k-th row (the means in `summary.json` were taken by the run over every sample).

Method:

- A member's numbers are its run's own (`summary.json`, `analysis.json`): the drag, N_c and
  the intruder's stress averaged after the transient (0.02 m of travel), sigma_s, the angular
  contact counts and the stress PDF.
- A study point (the same config but the seed) is summarized by the mean over its seeds and
  the standard error of that mean (spread over seeds / sqrt(n)): what another set of
  packings would give. A member stopped by the overlap guard (jammed) has no steady drag and
  is left out of its point's mean; the point says how many jammed.
- Ratios of two points: the ratio of their means, the error propagated from both standard
  errors. Where both points run on the same packings (mu = 0.5 against mu = 0), the ratio is
  taken seed by seed and its error is the standard error of those ratios (paired).
- The V exponent: least squares of log F_D against log V for V >= 0.01 m/s, for each seed;
  the exponent is their mean and its error their standard error.
- A trend ("rises with X"): the last point minus the first, in units of their combined
  standard error; "rises" when that is above 2, "falls" below -2, otherwise "flat within
  errors".
- The wake (finding 9): the fraction of the intruder's contacts at |theta| > 90 deg, from
  the angular counts (`analysis.json`), mean over seeds.
- The stress PDF (finding 10): the intruder's mean stress with dumbbells over that of disks
  (friction), with the PDFs drawn.
"""

from __future__ import annotations

import json
import math
import sys
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
sys.path.insert(0, str(HERE.parent / "box_ladder"))
import ladder  # noqa: E402  (the box ladder's collect and reader)

SMALL_FILES = ("config.toml", "summary.json", "analysis.json", "timeseries.csv")
MAX_ROWS = 500


# --------------------------------------------------------------------------------------------
# collecting and reading


def _thin(path: Path, max_rows: int = MAX_ROWS) -> None:
    lines = path.read_text().splitlines(keepends=True)
    if len(lines) - 1 > max_rows:
        step = math.ceil((len(lines) - 1) / max_rows)
        path.write_text("".join([lines[0]] + lines[1::step]))


#: the coarse-grained fields kept (float32) from a member's `fields.npz`
FIELDS = ("pressure", "velocity", "shear", "area_fraction", "inside", "offsets_x",
          "offsets_y", "frames")


def collect(out_dir: str | Path, results: Path = RESULTS) -> int:
    """Copy the small files of every member under `out_dir` into `results` (thinning long
    time series, keeping the maps of `FIELDS` in float32 as `fields.npz`).
    **Returns:** the number of member folders copied."""
    out = Path(out_dir)
    count = ladder.collect(out, results, names=SMALL_FILES)
    for series in results.glob("*/scan_*/*/timeseries.csv"):
        _thin(series)
    for source in out.glob("*/scan_*/*/fields.npz"):
        target = results / source.relative_to(out)
        if target.parent.exists() and "mu=0/" not in str(target):  # figures use mu = 0.5
            with np.load(source) as z:
                kept = {k: (z[k].astype(np.float32) if z[k].dtype == np.float64 else z[k])
                        for k in FIELDS}
            np.savez_compressed(target, **kept)
    return count


def load(results: Path = RESULTS) -> list[dict]:
    """Every collected member as a point dict (`point`)."""
    out = []
    for folder in sorted(results.glob("*/scan_*/[0-9][0-9][0-9]*")):
        config = tomllib.loads((folder / "config.toml").read_text())
        summary = _json(folder / "summary.json")
        analysis = _json(folder / "analysis.json")
        out.append(point(str(folder.relative_to(results)), config, summary, analysis))
    return out


def _json(path: Path):
    return json.loads(path.read_text()) if path.exists() else None


def _rear_fraction(angular: dict | None) -> float:
    if not angular:
        return math.nan
    theta, count = np.asarray(angular["theta"]), np.asarray(angular["n_contacts"], float)
    total = np.nansum(count)
    return float(np.nansum(count[np.abs(theta) > 90]) / total) if total > 0 else math.nan


def point(folder: str, config: dict, summary: dict | None, analysis: dict | None) -> dict:
    """One member: its study parameters and its measured numbers (nan while running)."""
    s = summary or {}
    outcome = ladder.member_outcome(summary)
    a = analysis or {}
    return dict(
        folder=folder, study=folder.split("/")[0], outcome=outcome,
        phi=config["system"]["phi"], dumbbell_fraction=config["system"]["dumbbell_fraction"],
        seed=config["system"]["seed"], mu=config["contact"]["mu"],
        diameter=config["intruder"]["diameter"], velocity=config["intruder"]["velocity"],
        grains=s.get("n_grains"), wall_time_s=s.get("wall_time_s", math.nan),
        drag=_number(s.get("drag_mean")), drag_err=_number(s.get("drag_err")),
        contacts=_number(s.get("contacts_mean")), sigma_s=_number(s.get("sigma_s")),
        stress=_number(s.get("intruder_stress_mean")),
        rear_fraction=_rear_fraction(a.get("angular")), analysis=analysis)


def _number(value) -> float:
    return math.nan if value is None else float(value)


# --------------------------------------------------------------------------------------------
# statistics over seeds

#: a study point's defaults: study A's condition at the size of this study
BASE = dict(phi=0.77, dumbbell_fraction=0.5, mu=0.5, diameter=0.05, velocity=0.25)
#: Fig. 7's velocity curves beside BASE's (half dumbbells, mu = 0.5): `(dumbbell_fraction,
#: mu)` of the `b_v*.toml` sweeps
FIG7_CURVES = ((0.0, 0.5), (1.0, 0.5), (0.0, 0.0), (0.5, 0.0), (1.0, 0.0))


def select(points: list[dict], **where) -> list[dict]:
    """The finished (steady) members at `BASE` updated by `where`."""
    want = dict(BASE, **where)
    return [p for p in points if p["outcome"] == "steady"
            and all(math.isclose(p[k], v) for k, v in want.items())]


def jammed(points: list[dict], **where) -> int:
    want = dict(BASE, **where)
    return sum(p["outcome"] == "jammed" and all(math.isclose(p[k], v) for k, v in want.items())
               for p in points)


def mean_se(values) -> tuple[float, float, int]:
    """Mean, its standard error over the values (seeds), and their number."""
    v = np.asarray([x for x in values if math.isfinite(x)], float)
    if len(v) == 0:
        return math.nan, math.nan, 0
    se = float(v.std(ddof=1) / math.sqrt(len(v))) if len(v) > 1 else math.nan
    return float(v.mean()), se, len(v)


def stat(points, quantity: str = "drag", **where) -> tuple[float, float, int]:
    """A quantity's mean over the seeds of one point, its standard error, the seed count."""
    return mean_se(p[quantity] for p in select(points, **where))


def ratio(a: tuple, b: tuple) -> tuple[float, float]:
    """a / b for two `(mean, se, n)`, the error propagated."""
    r = a[0] / b[0]
    return r, abs(r) * math.hypot(a[1] / a[0], b[1] / b[0])


def paired_ratio(points, quantity: str, top: dict, bottom: dict) -> tuple[float, float, int]:
    """The seed-by-seed ratio of two points on the same packings: mean, standard error, n."""
    lows = {p["seed"]: p[quantity] for p in select(points, **bottom)}
    return mean_se(p[quantity] / lows[p["seed"]] for p in select(points, **top)
                   if p["seed"] in lows)


def exponent(points, v_min: float = 0.01, **where) -> tuple[float, float, int, list]:
    """The V exponent of the drag (log-log least squares over V >= v_min), per seed, then
    mean and standard error over seeds. **Returns:** `(mean, se, n_seeds, velocities)`."""
    want = {k: v for k, v in dict(BASE, **where).items() if k != "velocity"}
    chosen = [p for p in points if p["outcome"] == "steady" and p["velocity"] >= v_min
              and all(math.isclose(p[k], v) for k, v in want.items())]
    per_seed = {}
    for p in chosen:
        per_seed.setdefault(p["seed"], []).append((p["velocity"], p["drag"]))
    slopes = [np.polyfit(np.log([v for v, _ in vd]), np.log([f for _, f in vd]), 1)[0]
              for vd in per_seed.values() if len(vd) >= 3 and all(f > 0 for _, f in vd)]
    mean, se, n = mean_se(slopes)
    return mean, se, n, sorted({p["velocity"] for p in chosen})


def trend(points, quantity: str, axis: str, values: list, **where) -> dict:
    """A quantity at each value of `axis` (the others at BASE updated by `where`): the points
    and the verdict of the last against the first (see the module docstring)."""
    rows = [(v, *stat(points, quantity, **dict(where, **{axis: v}))) for v in values]
    rows = [r for r in rows if r[3] > 0]
    if len(rows) < 2:
        return dict(rows=rows, z=math.nan, verdict="not measured")
    first, last = rows[0], rows[-1]
    z = (last[1] - first[1]) / math.hypot(first[2], last[2])
    verdict = "rises" if z > 2 else "falls" if z < -2 else "flat within errors"
    return dict(rows=rows, z=z, verdict=verdict)


# --------------------------------------------------------------------------------------------
# the findings


def _pm(value: float, error: float, digits: int = 2) -> str:
    if not math.isfinite(value):
        return "not measured"
    if not math.isfinite(error):
        return f"{value:.{digits + 1}g} (one seed)"
    return f"{value:.{digits + 1}g} +- {error:.{digits}g}"


def _trend_text(t: dict, axis: str) -> str:
    cells = ", ".join(f"{v:g}: {_pm(m, e)}" for v, m, e, _ in t["rows"])
    return f"{axis} {cells} ({t['verdict']})"


def _verdict(ok: bool | None) -> str:
    return "open" if ok is None else "reproduced" if ok else "not reproduced"


def findings(points: list[dict]) -> list[dict]:
    """The ten findings: `number`, `paper`, `measured` (text), `verdict`."""
    fractions, phis = [0.0, 0.5, 1.0], [0.43, 0.6, 0.77]
    diameters, velocities = [0.01, 0.025, 0.05, 0.1], [0.005, 0.01, 0.025, 0.05, 0.1, 0.25]
    out = []

    out.append(_finding_1(points))

    friction = trend(points, "drag", "dumbbell_fraction", fractions)
    out.append(dict(number=2, paper="with friction, drag rises with dumbbell fraction",
                    measured="drag (N) at " + _trend_text(friction, "fraction"),
                    verdict=_verdict(None if not friction["rows"] else
                                     friction["verdict"] == "rises")))

    out.append(_finding_3(points, fractions, velocities))

    paired = [(f, *paired_ratio(points, "drag", dict(dumbbell_fraction=f),
                                dict(dumbbell_fraction=f, mu=0.0))) for f in fractions]
    paired = [r for r in paired if r[3] > 0]
    text = "; ".join(f"fraction {f:g}: {_pm(r, e)} ({n} seeds, paired)" for f, r, e, n in paired)
    verdict = "open"
    if len(paired) == 3:
        disks, dumbbells = paired[0][1], paired[-1][1]
        rises = disks > 1 and dumbbells - 2 * paired[-1][2] > disks + 2 * paired[0][2]
        # the magnitudes: within a factor 1.5 of the paper's 3x and 9x
        close = 2 <= disks <= 4.5 and 6 <= dumbbells <= 13.5
        verdict = ("reproduced" if rises and close else
                   "partly: the rise from disks to dumbbells, not the paper's 3x and 9x"
                   if rises else "not reproduced")
    out.append(dict(number=4, paper="frictional drag 3x (disks) to 9x (dumbbells) the "
                    "frictionless", measured=text or "not measured", verdict=verdict))

    low, high = stat(points, phi=0.43), stat(points, phi=0.77)
    r5 = ratio(high, low) if low[2] and high[2] else (math.nan, math.nan)
    out.append(dict(number=5, paper="drag at phi = 0.82 about 10x drag at 0.43",
                    measured=(f"drag(0.77) / drag(0.43) = {_pm(*r5)} (0.82 jams in this box: "
                              "Part 1)"),
                    verdict="not testable at this size (0.82 jams here); 0.77 already gives "
                    f"{r5[0]:.1f}x"))

    small, large = stat(points, diameter=0.01), stat(points, diameter=0.1)
    r6 = ratio(large, small) if small[2] and large[2] else (math.nan, math.nan)
    collapse = _collapse(points, diameters)
    verdict = "open"
    if math.isfinite(r6[0]):
        collapses = collapse[0] < collapse[1]
        near_six = 4 <= r6[0] <= 9  # within a factor 1.5 of the paper's 6x
        verdict = ("reproduced" if collapses and near_six else
                   f"partly: F_D / D collapses better than F_D, but the ratio is {r6[0]:.0f}x"
                   if collapses else "not reproduced")
    out.append(dict(number=6, paper="drag(D = 0.1) about 6x drag(D = 0.01); F_D / D collapses",
                    measured=(f"drag(0.1) / drag(0.01) = {_pm(*r6)}; relative spread across D "
                              f"of F_D / D {collapse[0]:.2f} against {collapse[1]:.2f} for F_D"),
                    verdict=verdict))

    for number, quantity, name in ((7, "contacts", "N_c"), (8, "sigma_s", "sigma_s")):
        trends = dict(V=trend(points, quantity, "velocity", velocities),
                      fraction=trend(points, quantity, "dumbbell_fraction", fractions),
                      phi=trend(points, quantity, "phi", phis),
                      D=trend(points, quantity, "diameter", diameters))
        measured = "; ".join(_trend_text(t, axis) for axis, t in trends.items())
        verdicts = [t["verdict"] == "rises" for t in trends.values()
                    if t["verdict"] != "not measured"]
        ok = None if len(verdicts) < 4 else all(verdicts)
        risen = [a for a, t in trends.items() if t["verdict"] == "rises"]
        if len(verdicts) == 4 and not ok and risen:
            verdict = "partly: rises with " + ", ".join(risen)
        elif verdicts and len(verdicts) < 4:
            verdict = ("open; so far rises with " + ", ".join(risen) if risen
                       else "open; no rise so far")
        else:
            verdict = _verdict(ok)
        out.append(dict(number=number, paper=f"{name} rises with V, dumbbell fraction "
                        "(friction), phi and D", measured=measured, verdict=verdict))

    v_slow = min((p["velocity"] for p in points if p["outcome"] == "steady"),
                 default=BASE["velocity"])
    rear_slow = stat(points, "rear_fraction", velocity=v_slow)
    rear_fast = stat(points, "rear_fraction")
    ok = None if not rear_slow[2] else rear_slow[0] < 0.05
    out.append(dict(number=9, paper="a wake: no contacts behind the intruder (|theta| > 90 deg)",
                    measured=(f"fraction of contacts at |theta| > 90 deg: {_pm(*rear_slow[:2])} "
                              f"at V = {v_slow:g}, {_pm(*rear_fast[:2])} at 0.25 m/s"),
                    verdict=_verdict(ok)))

    disks, dumbbells = stat(points, "stress", dumbbell_fraction=0.0), \
        stat(points, "stress", dumbbell_fraction=1.0)
    r10 = ratio(dumbbells, disks) if disks[2] and dumbbells[2] else (math.nan, math.nan)
    ok = None if not math.isfinite(r10[0]) else r10[0] - 2 * r10[1] > 1
    out.append(dict(number=10, paper="intruder stress PDF at higher stress with dumbbells",
                    measured=f"mean intruder stress, dumbbells / disks (friction): {_pm(*r10)}",
                    verdict=_verdict(ok)))
    return out


def _finding_1(points: list[dict]) -> dict:
    """The V exponent of BASE's curve and of each of Fig. 7's curves that has at least two
    seeds; reproduced when every measured exponent is within two standard errors of 2, partly
    when some are (the verdict names the curves that are not), not reproduced when none is."""
    slope, slope_err, n, vs = exponent(points)
    measured = (f"exponent {_pm(slope, slope_err)} over V = "
                f"{', '.join(f'{v:g}' for v in vs)} m/s ({n} seeds)")
    base = f"fraction {BASE['dumbbell_fraction']:g}, mu {BASE['mu']:g}"
    judged = {base: abs(slope - 2) <= 2 * slope_err} if n >= 2 else {}
    curves = []
    for fraction, mu in FIG7_CURVES:
        s_c, e_c, n_c, vs_c = exponent(points, dumbbell_fraction=fraction, mu=mu)
        if n_c:
            curves.append(f"fraction {fraction:g}, mu {mu:g}: {_pm(s_c, e_c)} over "
                          f"{len(vs_c)} velocities ({n_c} seeds)")
        if n_c >= 2:
            judged[f"fraction {fraction:g}, mu {mu:g}"] = abs(s_c - 2) <= 2 * e_c
    if curves:
        measured += "; Fig. 7's curves: " + "; ".join(curves)
    off = [name for name, ok in judged.items() if not ok]
    if n < 2:
        verdict = "open"
    elif not off:
        verdict = "reproduced"
    elif len(off) < len(judged):
        verdict = "partly: V^2 within errors except for " + ", ".join(off)
    else:
        verdict = "not reproduced"
    return dict(number=1, paper="F_D ~ V^2 for V > 0.01 m/s", measured=measured,
                verdict=verdict)


def _finding_3(points: list[dict], fractions: list, velocities: list) -> dict:
    """Without friction, the drag's largest / smallest over the dumbbell fractions at BASE's V
    and at each other V where every fraction is measured (Fig. 7a); reproduced when each
    ratio is below 1.5."""
    frictionless = trend(points, "drag", "dumbbell_fraction", fractions, mu=0.0)
    spread = _spread(frictionless["rows"])
    measured = ("drag (N) at " + _trend_text(frictionless, "fraction")
                + f"; largest / smallest {spread:.2f}")
    spreads = {}
    for v in velocities:
        rows = trend(points, "drag", "dumbbell_fraction", fractions, mu=0.0, velocity=v)["rows"]
        if len(rows) == len(fractions) and not math.isclose(v, BASE["velocity"]):
            spreads[v] = _spread(rows)
    if spreads:
        measured += "; at " + ", ".join(f"V = {v:g}: {s:.2f}" for v, s in spreads.items())
    ok = None if not frictionless["rows"] else max([spread, *spreads.values()]) < 1.5
    return dict(number=3, paper="without friction, drag nearly independent of dumbbell "
                "fraction", measured=measured, verdict=_verdict(ok))


def _spread(rows) -> float:
    means = [m for _, m, _, _ in rows]
    return max(means) / min(means) if len(means) > 1 else math.nan


def _collapse(points, diameters) -> tuple[float, float]:
    """Relative spread (std / mean) across D of the seed-mean F_D / D, and of F_D."""
    means = [(d, stat(points, diameter=d)[0]) for d in diameters]
    means = [(d, m) for d, m in means if math.isfinite(m)]
    if len(means) < 2:
        return math.nan, math.nan
    drag = np.array([m for _, m in means])
    scaled = drag / np.array([d for d, _ in means])
    return float(scaled.std() / scaled.mean()), float(drag.std() / drag.mean())


def markdown(rows: list[dict]) -> str:
    lines = ["| # | finding (paper) | jaxgran (mean over seeds +- standard error) | verdict |",
             "|---|---|---|---|"]
    lines += [f"| {r['number']} | {r['paper']} | {r['measured']} | {r['verdict']} |"
              for r in rows]
    return "\n".join(lines)


def points_table(points: list[dict]) -> str:
    """One line per study point: the mean over seeds of each quantity."""
    keys = ("phi", "dumbbell_fraction", "mu", "diameter", "velocity")
    groups = {}
    for p in points:
        groups.setdefault(tuple(p[k] for k in keys), []).append(p)
    lines = ["| phi | dumbbells | mu | D (m) | V (m/s) | seeds steady / jammed / running | "
             "F_D (N) | N_c | sigma_s (N/m^2) | intruder stress (N/m) | rear contacts |",
             "|" + "---|" * 11]
    for key, members in sorted(groups.items()):
        steady = [p for p in members if p["outcome"] == "steady"]
        count = (f"{len(steady)} / {sum(p['outcome'] == 'jammed' for p in members)} / "
                 f"{sum(p['outcome'] == 'running' for p in members)}")
        cells = [_pm(*mean_se(p[q] for p in steady)[:2])
                 for q in ("drag", "contacts", "sigma_s", "stress", "rear_fraction")]
        lines.append("| " + " | ".join([f"{k:g}" for k in key] + [count] + cells) + " |")
    return "\n".join(lines)


# --------------------------------------------------------------------------------------------
# figures (the paper's, from this study's results)


def _pyplot():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _errorbar(ax, points, axis: str, values, quantity: str = "drag", scale=None,
              label=None, **where):
    rows = [(v, *stat(points, quantity, **dict(where, **{axis: v}))) for v in values]
    rows = [r for r in rows if r[3] > 0]
    if rows:
        x = np.array([r[0] for r in rows])
        factor = np.array([scale(v) for v in x]) if scale else np.ones(len(x))
        ax.errorbar(x, np.array([r[1] for r in rows]) / factor,
                    yerr=np.nan_to_num(np.array([r[2] for r in rows])) / factor,
                    fmt="o-", ms=4, capsize=3, label=label)
    return rows


def draw_trends(points: list[dict], path: Path) -> Path:
    """Figs 2, 7, 8, 9 as this study has them: drag, N_c and sigma_s against V (half
    dumbbells), against dumbbell fraction (mu 0.5 and 0), against phi and against D (with
    F_D / D); every error bar the standard error over seeds."""
    plt = _pyplot()
    axes_spec = (("velocity", [0.005, 0.01, 0.025, 0.05, 0.1, 0.25], "V (m/s)"),
                 ("dumbbell_fraction", [0.0, 0.5, 1.0], "dumbbell fraction"),
                 ("phi", [0.43, 0.6, 0.77], "phi"),
                 ("diameter", [0.01, 0.025, 0.05, 0.1], "D (m)"))
    quantities = (("drag", "F_D (N)"), ("contacts", "N_c"), ("sigma_s", "sigma_s (N/m^2)"))
    fig, axes = plt.subplots(len(quantities), len(axes_spec), figsize=(16, 10), squeeze=False)
    for col, (axis, values, label) in enumerate(axes_spec):
        for row, (quantity, ylabel) in enumerate(quantities):
            ax = axes[row, col]
            _errorbar(ax, points, axis, values, quantity,
                      label="fraction 0.5, mu = 0.5" if axis == "velocity" else "mu = 0.5")
            if axis == "velocity":  # Fig. 7: the other fractions, with and without friction
                drawn = [_errorbar(ax, points, axis, values, quantity, dumbbell_fraction=f, mu=m,
                                   label=f"fraction {f:g}, mu = {m:g}")
                         for f, m in FIG7_CURVES]
                if any(drawn):
                    ax.legend(fontsize=6)
            if axis == "dumbbell_fraction":
                _errorbar(ax, points, axis, values, quantity, mu=0.0, label="mu = 0")
                ax.legend(fontsize=7)
                ax.set_yscale("log")  # friction spreads the fractions over 30x
            if axis == "diameter" and quantity == "drag":
                twin = ax.twinx()
                rows = [(d, stat(points, diameter=d)) for d in values]
                rows = [(d, m) for d, (m, _, n) in rows if n]
                if rows:
                    twin.plot([d for d, _ in rows], [m / d for d, m in rows], "s--", color="C3",
                              ms=4, label="F_D / D (N/m)")
                    twin.set_ylabel("F_D / D (N/m)", color="C3")
            if axis in ("velocity", "diameter"):
                ax.set_xscale("log")
                if quantity == "drag":
                    ax.set_yscale("log")
            ax.set_xlabel(label)
            ax.set_ylabel(ylabel)
    velocities = np.array([0.005, 0.25])
    slope, _, n, _ = exponent(points)
    if n:
        ref = stat(points)[0]
        axes[0, 0].plot(velocities, ref * (velocities / 0.25) ** 2, "k:", lw=0.8,
                        label="V^2 through V = 0.25")
        axes[0, 0].legend(fontsize=7)
    fig.suptitle("phi = 0.77, half dumbbells, mu = 0.5, D = 0.05 m, V = 0.25 m/s unless "
                 "varied; walls at +-0.3 m, lx = 0.6 m; error bars: standard error over "
                 "seeds", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=100)
    plt.close(fig)
    return path


def draw_run_figures(points: list[dict], folder: Path) -> list[Path]:
    """Figs 4, 5, 6 (stress profile, stress PDF, angular distributions) for dumbbell fraction
    0, 0.5, 1 with friction (one line per seed, a colour per fraction) and Figs 10-11 (the
    fields of the first seed of each fraction)."""
    import sys as _sys

    _sys.path.insert(0, str(HERE.parents[1]))
    from jaxgran.report.figures import draw_angular, draw_field, draw_pdf, draw_profile

    plt = _pyplot()
    chosen = {f: select(points, dumbbell_fraction=f) for f in (0.0, 0.5, 1.0)}
    written = []
    fig, profile = plt.subplots(figsize=(6, 4.2))
    fig_pdf, pdf = plt.subplots(figsize=(6, 4.2))
    fig_ang, angular = plt.subplots(1, 2, figsize=(11, 4))
    for k, (fraction, members) in enumerate(chosen.items()):
        for m in members:
            label = f"dumbbells {fraction:g}, seed {m['seed']}"
            line = draw_profile(profile, m["analysis"], label=label, fit=False)
            line.set_color(f"C{k}")
            before = len(pdf.get_lines())
            draw_pdf(pdf, m["analysis"], label=label)
            for line in pdf.get_lines()[before:]:
                line.set_color(f"C{k}")
            before = [len(ax.get_lines()) for ax in angular]
            draw_angular(angular, m["analysis"], label=label)
            for ax, n in zip(angular, before, strict=True):
                ax.get_lines()[n].set_color(f"C{k}")  # the data line (guides follow it)
    for figure, ax, name in ((fig, profile, "fig4_stress_profile.png"),
                             (fig_pdf, pdf, "fig5_stress_pdf.png"),
                             (fig_ang, angular[0], "fig6_angular.png")):
        if ax.get_legend_handles_labels()[0]:
            ax.legend(fontsize=6)
        figure.tight_layout()
        figure.savefig(folder / name, dpi=100)
        plt.close(figure)
        written.append(folder / name)
    firsts = [(f, ms[0]) for f, ms in chosen.items() if ms]
    fields = [(f, m, RESULTS / m["folder"] / "fields.npz") for f, m in firsts]
    fields = [(f, m, path) for f, m, path in fields if path.exists()]
    if fields:
        names = (("pressure", "pressure P (N/m)", "inferno"), ("velocity", "speed (m/s)",
                 "viridis"), ("shear", "|sigma_xy| (N/m)", "magma"),
                 ("area_fraction", "area fraction", "cividis"))
        fig, axes = plt.subplots(len(fields), len(names), figsize=(16, 3.6 * len(fields)),
                                 squeeze=False)
        for row, (fraction, m, path) in enumerate(fields):
            with np.load(path) as z:
                maps = {k: z[k] for k in z.files}
            for col, (name, label, cmap) in enumerate(names):
                draw_field(axes[row, col], maps, name, f"dumbbells {fraction:g}: {label}",
                           cmap, 0.5 * m["diameter"])
        fig.tight_layout()
        fig.savefig(folder / "fig10_11_fields.png", dpi=90)
        plt.close(fig)
        written.append(folder / "fig10_11_fields.png")
    return written


def main(argv: list[str]) -> None:
    if argv[:1] == ["collect"]:
        print(f"{collect(argv[1])} members copied into {RESULTS}")
    elif argv[:1] == ["table"]:
        print(markdown(findings(load())))
    elif argv[:1] == ["points"]:
        print(points_table(load()))
    elif argv[:1] == ["figures"]:
        folder = HERE / "figures"
        folder.mkdir(exist_ok=True)
        points = load()
        for path in [draw_trends(points, folder / "fig2_7_8_9_trends.png"),
                     *draw_run_figures(points, folder)]:
            print(path)
    else:
        raise SystemExit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
