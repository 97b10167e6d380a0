"""The paper's figures from output folders (matplotlib, written as PNG files).

A run folder (`jaxgran run`) gives

- `stress_profile.png` (Fig. 4): the time-averaged stress of the grains ahead of the
  intruder against their distance from its surface, the least-squares line that gives
  `sigma_s` over its fit range, and the system's mean stress;
- `stress_pdf.png` (Fig. 5): the PDF of the intruder's stress over time;
- `angular.png` (Fig. 6): `N_ctheta` and `P_theta` against the angle from the direction of
  motion (0 deg front, +-180 deg rear, positive above);
- `contact_types.png` (Fig. 3): dumbbell contacts of type a (both lobes on one partner) and
  b (one lobe) against travel;
- `fields.png` (Figs. 10, 11): the coarse-grained pressure, speed, |sigma_xy| and area
  fraction in the intruder's frame, on the disk around it;
- `force_chains.png`: the last state, grains to scale, each contact drawn as a line between
  the centres whose width follows its normal force.

A scan folder (`jaxgran scan`) gives `scan_panels.png` (Figs. 2, 7, 8, 9: drag, `sigma_s` and
`N_c` against V on log axes, with error bars, one series per value of the other scanned keys;
`F_D / D` too when the intruder's diameter is scanned), and the members' profiles, PDFs and
angular distributions overlaid (`scan_profiles.png`, `scan_stress_pdf.png`,
`scan_angular.png`). Every figure is written to a temporary name and renamed.
"""

from __future__ import annotations

import dataclasses
import json
import math
from pathlib import Path

import numpy as np

from ..io import atomic

__all__ = ["RUN_FIGURES", "RunView", "draw_fit", "drag_figure", "run_figure", "run_figure_names",
           "run_figures", "scan_figures"]


@dataclasses.dataclass(frozen=True)
class RunView:
    """What a run's figures show of its config: the values of their titles, and the travel
    axis (`dt`, `transient`). The study layer makes one (`study.specs.run_view`); the figures
    read nothing else of the config.

    Fields: `velocity` (m/s), `phi`, `mu`, `dumbbell_fraction`, `intruder_diameter` (m),
    `dt` (s), `transient` (m of travel).
    """

    velocity: float
    phi: float
    mu: float
    dumbbell_fraction: float
    intruder_diameter: float
    dt: float
    transient: float

    @classmethod
    def from_config(cls, config: dict) -> RunView:
        """The view of a resolved config dict: the report layer's one reader of a config,
        for callers of `run_figures` that pass the dict (or no view: the folder's
        `config.toml`).

        **Returns:** the `RunView`."""
        return cls(velocity=config["intruder"]["velocity"], phi=config["system"]["phi"],
                   mu=config["contact"]["mu"],
                   dumbbell_fraction=config["system"]["dumbbell_fraction"],
                   intruder_diameter=config["intruder"]["diameter"], dt=config["run"]["dt"],
                   transient=config["run"]["transient"])

    @property
    def title(self) -> str:
        """One line of the run's values, for the figures' titles."""
        return (f"V = {self.velocity:g} m/s, phi = {self.phi:g}, mu = {self.mu:g}, "
                f"dumbbells {self.dumbbell_fraction:g}, D = {self.intruder_diameter:g} m")


def subplots(*args, **kwargs):
    """`(figure, axes)` as `pyplot.subplots` gives, on a bare `matplotlib.figure.Figure`:
    no pyplot state and no backend switch, so figures are written the same from a script, a
    worker process or a notebook (whose inline backend stays as it was)."""
    from matplotlib.figure import Figure

    figsize = kwargs.pop("figsize", None)
    fig = Figure(figsize=figsize)
    return fig, fig.subplots(*args, **kwargs)


def _save(fig, path: Path) -> Path:
    fig.tight_layout()
    return atomic.save_figure(fig, path, dpi=130)


def _nan(values) -> np.ndarray:
    """A JSON list (null for NaN) as a float array."""
    return np.array([np.nan if v is None else v for v in values], float)


def _num(value) -> float:
    """A JSON number (null for NaN) as a float."""
    return float("nan") if value is None else float(value)


# --------------------------------------------------------------------------------------------
# one run


def draw_profile(ax, reduced: dict, label: str | None = None, fit: bool = True):
    """Fig. 4 on `ax`: sigma against distance from the surface (and the fit and mean)."""
    p = reduced["profile"]
    d, sigma = np.asarray(p["distance"]), _nan(p["sigma"])
    line = ax.plot(d, sigma, "o-", ms=3, lw=1, label=label)[0]
    f = p["fit"]
    if fit and math.isfinite(_num(f.get("slope"))):
        x = d[d <= _num(f["fit_end"]) + 1e-12]
        ax.plot(x, f["intercept"] + f["slope"] * x, "--", color=line.get_color(), lw=1)
    if label is None and math.isfinite(_num(p["system_mean"])):
        ax.axhline(p["system_mean"], color="0.5", lw=0.8, ls=":", label="system mean")
    ax.set_xlabel("distance from the intruder's surface (m)")
    ax.set_ylabel("sigma (N/m)")
    return line


def draw_pdf(ax, reduced: dict, label: str | None = None):
    """Fig. 5 on `ax`: the PDF Psi of the intruder's stress."""
    s = reduced["intruder_stress"]
    edges, pdf = np.asarray(s["edges"]), np.asarray(s["pdf"])
    if len(pdf):
        centres = np.sqrt(edges[1:] * edges[:-1])
        shown = pdf > 0
        loaded = _num(s.get("loaded_fraction"))
        text = f"{label}: " if label else ""
        ax.plot(centres[shown], pdf[shown], "o-", ms=3, lw=1,
                label=f"{text}loaded {100 * loaded:.0f}% of the time")
        ax.set_xscale("log")
        ax.set_yscale("log")
    ax.set_xlabel("intruder stress sigma (N/m), samples in compression")
    ax.set_ylabel("PDF Psi (m/N)")


def draw_angular(axes, reduced: dict, label: str | None = None):
    """Fig. 6 on two axes: N_ctheta and P_theta against theta."""
    a = reduced["angular"]
    theta = np.asarray(a["theta"])
    axes[0].plot(theta, _nan(a["n_contacts"]), "o-", ms=3, lw=1, label=label)
    axes[1].plot(theta, _nan(a["force_per_arc"]), "o-", ms=3, lw=1, label=label)
    axes[0].set_ylabel(f"N_c,theta (per {a['bin_width']:g} deg)")
    axes[1].set_ylabel("P_theta (N/m)")
    for ax in axes:
        ax.set_xlabel("theta (deg; 0 front, +-180 rear, > 0 above)")
        ax.set_xlim(-180, 180)
        ax.set_xticks(range(-180, 181, 90))
        for edge in (-90, 90):
            ax.axvline(edge, color="0.8", lw=0.8)


def _reduced(folder: Path) -> dict:
    return json.loads((folder / "analysis.json").read_text())


def _stress_profile(folder: Path, view: RunView) -> Path:
    reduced = _reduced(folder)
    fig, ax = subplots(figsize=(5.5, 4))
    draw_profile(ax, reduced)
    fit = reduced["profile"]["fit"]
    ax.set_title(f"{view.title}\nsigma_s = {_num(reduced['sigma_s']):.3g} +- "
                 f"{_num(reduced.get('sigma_s_err')):.2g} N/m^2 over "
                 f"{fit['fit_bins']} bins" + ("" if fit["reached_mean"] else
                                               " (never reaches the mean)"), fontsize=8)
    ax.legend(fontsize=7)
    return _save(fig, folder / "stress_profile.png")


def _stress_pdf(folder: Path, view: RunView) -> Path:
    fig, ax = subplots(figsize=(5.5, 4))
    draw_pdf(ax, _reduced(folder))
    ax.set_title(view.title, fontsize=8)
    if ax.get_lines():
        ax.legend(fontsize=7)
    return _save(fig, folder / "stress_pdf.png")


def _angular(folder: Path, view: RunView) -> Path:
    fig, axes = subplots(1, 2, figsize=(10, 3.8))
    draw_angular(axes, _reduced(folder))
    fig.suptitle(view.title, fontsize=9)
    return _save(fig, folder / "angular.png")


def _contact_types(folder: Path, view: RunView) -> Path:
    with np.load(folder / "samples.npz") as z:
        samples = {k: z[k] for k in ("step", "contacts_a", "contacts_b")}
    travel = view.velocity * view.dt * samples["step"]
    fig, ax = subplots(figsize=(6, 3.5))
    ax.plot(travel, samples["contacts_a"], lw=0.8, label="a: both lobes on one partner")
    ax.plot(travel, samples["contacts_b"], lw=0.8, label="b: one lobe")
    ax.axvline(view.transient, color="0.6", ls="--", lw=0.8)
    ax.set_xlabel("intruder travel (m)")
    ax.set_ylabel("dumbbell contacts")
    ax.set_title(view.title, fontsize=8)
    ax.legend(fontsize=7)
    return _save(fig, folder / "contact_types.png")


def draw_field(ax, fields: dict, name: str, label: str, cmap="viridis", intruder_radius=None):
    """One field map on `ax`, in the intruder's frame, NaN outside the disk."""
    values = np.asarray(fields[name], float)
    if values.ndim == 3:  # a vector: its magnitude
        values = np.hypot(values[..., 0], values[..., 1])
    values = np.where(fields["inside"], values, np.nan)
    x, y = fields["offsets_x"], fields["offsets_y"]
    h = float(x[1] - x[0]) if len(x) > 1 else 1.0
    image = ax.imshow(values, origin="lower", cmap=cmap,
                      extent=(x[0] - h / 2, x[-1] + h / 2, y[0] - h / 2, y[-1] + h / 2))
    if intruder_radius:
        import matplotlib.patches as mpatches

        ax.add_patch(mpatches.Circle((0, 0), intruder_radius, color="white", ec="k", lw=0.5))
    ax.set_xlabel("x - x_I (m)")
    ax.set_ylabel("y - y_I (m)")
    ax.set_title(label, fontsize=9)
    ax.figure.colorbar(image, ax=ax, shrink=0.85)


def _fields(folder: Path, view: RunView) -> Path:
    with np.load(folder / "fields.npz") as z:
        fields = {k: z[k] for k in z.files}
    fig, axes = subplots(2, 2, figsize=(9, 8))
    radius = 0.5 * view.intruder_diameter
    for ax, (name, label, cmap) in zip(axes.flat, (
            ("pressure", "pressure P (N/m)", "inferno"),
            ("velocity", "speed |v| (m/s)", "viridis"),
            ("shear", "|sigma_xy| (N/m)", "magma"),
            ("area_fraction", "area fraction phi", "cividis")), strict=True):
        draw_field(ax, fields, name, label, cmap, radius)
    fig.suptitle(f"{view.title}; {int(fields['frames'])} frames", fontsize=9)
    return _save(fig, folder / "fields.png")


def draw_force_chains(ax, atoms, network: dict, width: float = 3.0, window=None):
    """The grains of `atoms` to scale and each contact of `network` (`analysis.force_network`)
    as a line between centres, of width `width` points at the largest normal force."""
    from matplotlib.collections import LineCollection

    from .packing_picture import draw_packing, zoom_window

    window = zoom_window(atoms, window)
    draw_packing(atoms, ax, window=window, colors={1: "#e4e4e4", 2: "#b0b0b0", 3: "#f2b0b0",
                                                   4: "#ffd8a8"})
    normal = np.asarray(network["normal"])
    if len(normal):
        segments = np.stack([network["start"], network["end"]], 1)
        xlo, _, _, _ = (float(v) for v in atoms.box)
        lx = float(network["lx"])
        # the view is of the box: shift each segment's start into it, as the disks are
        shift = xlo + np.mod(segments[:, 0, 0] - xlo, lx) - segments[:, 0, 0]
        segments[:, :, 0] += shift[:, None]
        lines = LineCollection(segments, linewidths=width * normal / normal.max(),
                               colors="k", capstyle="round")
        ax.add_collection(lines, autolim=False)
    return ax


def _force_chains(folder: Path, view: RunView) -> Path:
    from ..io.lammps_data import read_data

    atoms = read_data(folder / "final.data")
    with np.load(folder / "snapshot.npz") as z:
        network = {k: z[k] for k in z.files}
    fig, ax = subplots(figsize=(7, 6))
    half = max(4 * view.intruder_diameter, 0.05)
    draw_force_chains(ax, atoms, network, window=half)
    ax.set_title(f"{view.title}\nstep {int(network['step'])}: line width ~ normal force "
                 f"(largest {float(np.max(network['normal'], initial=0)):.3g} N)", fontsize=8)
    return _save(fig, folder / "force_chains.png")


#: a run folder's figures: the file each one writes, the function that draws it and the files
#: it reads (drawn only where they all exist), in the order `run_figures` draws them
RUN_FIGURES = {
    "stress_profile.png": (_stress_profile, ("analysis.json",)),
    "stress_pdf.png": (_stress_pdf, ("analysis.json",)),
    "angular.png": (_angular, ("analysis.json",)),
    "contact_types.png": (_contact_types, ("samples.npz",)),
    "fields.png": (_fields, ("fields.npz",)),
    "force_chains.png": (_force_chains, ("snapshot.npz", "final.data")),
}


def _view_of(folder: str | Path, view: RunView | dict | None = None) -> RunView:
    """The `RunView` of `run_figures`' arguments: `view` itself, a resolved config dict's
    view, or (None) the view of the folder's `config.toml` as it is."""
    import tomllib

    if view is None:
        view = tomllib.loads((Path(folder) / "config.toml").read_text())
    return RunView.from_config(view) if isinstance(view, dict) else view


def run_figure_names(folder: str | Path) -> list[str]:
    """The names (`RUN_FIGURES`) of the figures a run folder's files allow."""
    folder = Path(folder)
    return [name for name, (_, needs) in RUN_FIGURES.items()
            if all((folder / need).exists() for need in needs)]


def run_figure(folder: str | Path, view: RunView, name: str) -> Path:
    """Draw the run folder's figure `name` (a key of `RUN_FIGURES`). **Returns:** its path."""
    draw, _ = RUN_FIGURES[name]
    return draw(Path(folder), view)


def run_figures(folder: str | Path, view: RunView | dict | None = None, *,
                config: dict | None = None) -> list[Path]:
    """Every figure a run folder's files allow (see the module docstring).

    **Arguments:** the run `folder`; its `view` (`RunView`: the study layer passes one made
    from the resolved config, with the defaults of keys an older `config.toml` lacks). A
    resolved config dict is taken too (`RunView.from_config`); default: the folder's
    `config.toml` as it is.

    `config=` is the old name of `view`, kept for callers that pass it by keyword.

    **Returns:** the files written."""
    view = _view_of(folder, config if view is None else view)
    return [run_figure(folder, view, name) for name in run_figure_names(folder)]


def drag_figure(path: str | Path, travel, drag, transient: float, title: str) -> Path:
    """`drag.png`: the drag `[T]` (N) against the intruder's travel `[T]` (m), the end of the
    transient (m) marked. **Returns:** `path`."""
    fig, ax = subplots(figsize=(6, 3.5))
    ax.plot(travel, drag, lw=0.6)
    ax.axvline(transient, color="0.6", ls="--", lw=0.8)
    ax.set_xlabel("intruder travel (m)")
    ax.set_ylabel("drag F_D (N)")
    ax.set_title(title)
    fig.tight_layout()
    return atomic.save_figure(fig, path, dpi=120)


# --------------------------------------------------------------------------------------------
# a scan


def _label(key) -> str:
    return ", ".join(f"{a.split('.')[1]} = {v:g}" for a, v in key) or "all"


def _finite(x) -> bool:
    return isinstance(x, int | float) and math.isfinite(x)


def _panel(ax, series, value, error, ylabel, scale=None):
    for key, rows in series.items():
        good = [r for r in rows if not r.get("error") and _finite(r.get(value))
                and r[value] > 0]
        if not good:
            continue
        good.sort(key=lambda r: r["velocity"])
        v = np.array([r["velocity"] for r in good])
        factor = np.array([scale(r) for r in good]) if scale else 1.0
        y = np.array([r[value] for r in good]) / factor
        e = (np.array([r[error] if _finite(r.get(error)) else 0.0 for r in good]) / factor
             if error else None)
        ax.errorbar(v, y, yerr=e, fmt="o-", ms=4, capsize=2, lw=1, label=_label(key))
    ax.set_xscale("log")
    ax.set_yscale("log")
    ax.set_xlabel("V (m/s)")
    ax.set_ylabel(ylabel)


def _log_if_wide(ax, ratio: float = 30.0) -> None:
    """A log y axis when the curves span more than `ratio` (members of a scan differ by
    orders of magnitude; on a linear axis all but the largest lie flat at zero)."""
    values = np.concatenate([np.asarray(line.get_ydata(), float) for line in ax.get_lines()]
                            or [np.zeros(0)])
    positive = values[np.isfinite(values) & (values > 0)]
    if len(positive) and positive.max() > ratio * np.percentile(positive, 10):
        ax.set_yscale("log")


def _member_reduced(folder: Path, rows) -> list[tuple[dict, dict]]:
    out = []
    for row in rows:
        path = folder / str(row["folder"]) / "analysis.json"
        if path.exists():
            out.append((row, json.loads(path.read_text())))
    return out


def scan_figures(folder: str | Path) -> list[Path]:
    """The scan figures of a scan folder (see the module docstring). **Returns:** the files."""
    from ..io.scan_folder import read_scan, scan_summary
    from ..io.scan_folder import series_by_key as _series

    folder = Path(folder)
    rows = read_scan(folder)
    axes_names = scan_summary(folder)["axes"]
    for row in rows:
        row["error"] = row.get("error") if isinstance(row.get("error"), str) else ""
    series = _series(rows, axes_names)
    panels = [("drag_mean", "drag_err", "F_D (N)", None),
              ("sigma_s", "sigma_s_err", "sigma_s (N/m^2)", None),
              ("contacts_mean", None, "N_c", None)]
    if "intruder.diameter" in axes_names:
        panels.insert(1, ("drag_mean", "drag_err", "F_D / D (N/m)",
                          lambda r: r["intruder.diameter"]))
    fig, axes = subplots(1, len(panels), figsize=(4.2 * len(panels), 3.8))
    for ax, (value, error, label, scale) in zip(axes, panels, strict=True):
        _panel(ax, series, value, error, label, scale)
    axes[0].legend(fontsize=7)
    written = [_save(fig, folder / "scan_panels.png")]
    members = _member_reduced(folder, rows)
    if members:
        def name(row):
            return _label([(a, row[a]) for a in axes_names])

        fig, ax = subplots(figsize=(6, 4.2))
        for row, reduced in members:
            draw_profile(ax, reduced, label=name(row))
        _log_if_wide(ax)
        ax.legend(fontsize=6)
        written.append(_save(fig, folder / "scan_profiles.png"))
        fig, ax = subplots(figsize=(6, 4.2))
        for row, reduced in members:
            draw_pdf(ax, reduced, label=name(row))
        if ax.get_legend_handles_labels()[0]:  # no line when no member was ever loaded
            ax.legend(fontsize=6)
        written.append(_save(fig, folder / "scan_stress_pdf.png"))
        fig, axes = subplots(1, 2, figsize=(11, 4))
        for row, reduced in members:
            draw_angular(axes, reduced, label=name(row))
        axes[0].legend(fontsize=6)
        written.append(_save(fig, folder / "scan_angular.png"))
    return written


def draw_fit(path, t, observed, start, fitted, components, keys, history) -> Path:
    """The figure of `jaxgran fit`: the observed force components against time `[S]` with
    the series at the start `[S, C]` and at the fitted values, and the misfit's history."""
    n = len(components)
    fig, axes = subplots(1, n + 1, figsize=(4.2 * (n + 1), 3.2))
    for k, component in enumerate(components):
        ax = axes[k]
        ax.plot(t, observed[:, k], color="0.3", lw=2.2, label="observed")
        ax.plot(t, start[:, k], color="tab:orange", lw=1, ls="--", label="start")
        ax.plot(t, fitted[:, k], color="tab:blue", lw=1, label="fitted")
        ax.set_xlabel("t (s)")
        ax.set_ylabel(f"F_{component} on the intruder (N)")
        ax.legend(fontsize=7)
    ax = axes[n]
    for stage in sorted({h.get("stage", 1) for h in history}):
        rows = [(k, h) for k, h in enumerate(history) if h.get("stage", 1) == stage]
        ax.semilogy([k for k, _ in rows], [max(h["misfit"], 1e-300) for _, h in rows], "o-",
                    ms=3, label=f"first {rows[0][1]['span']} steps" if "span" in rows[0][1]
                    else None)
    ax.set_xlabel("L-BFGS iteration (all stages)")
    ax.set_ylabel("relative misfit over the stage's span")
    if any("span" in h for h in history):
        ax.legend(fontsize=7)
    ax.set_title(", ".join(keys), fontsize=8)
    return _save(fig, Path(path))
