"""The box ladder's results: collect them from a sweep folder, tabulate them, draw them.

    python studies/box_ladder/ladder.py collect OUT     # copy the small files into results/
    python studies/box_ladder/ladder.py table           # print the table (markdown)

`collect` copies, for every member of the sweeps in OUT (`OUT/SWEEP/scan_NNN/MEMBER`, as
`run.sh` lays them out), its `config.toml`, `summary.json` and `timeseries.csv` (no packings,
checkpoints or sample arrays) into `results/SWEEP/scan_NNN/MEMBER/`, and each sweep's
`sweep.csv` when there is one. A member still
running is copied as it stands (its `summary.json` is absent: "running" in the table). A
member that will not go on (its checkpoints lost) has a one-line `incomplete.txt` beside its
files in `results/`, saying why: "incomplete" in the table, its figures what it reached.

The table, per member (`member_row`):

- `outcome`: `steady` (the run reached its travel), `jammed` (stopped by the overlap guard:
  the grains in front of the intruder were pressed past `run.max_overlap` of a radius),
  `running`, `incomplete` (stopped for good before its travel: `incomplete.txt` says why);
- `slope`: dF/dX (N/m), least squares of the drag against the intruder's travel X over the
  samples after the transient (for a run stopped before the transient ended, over its
  second half; the drag, N_c and wall forces are averaged over the same samples), with its
  standard error from 10 blocks of samples (the spread of the blocks' own slopes /
  sqrt(10));
- `plateau`: the drag over the second half of the window minus the first half, against
  twice their combined block errors (`yes` when within);
- the drag at X = 1 cm (interpolated; the stiffness test compares it), the mean drag, N_c,
  the wall forces per metre (top, bottom) and the largest overlap.
"""

from __future__ import annotations

import csv
import json
import math
import shutil
import sys
import tomllib
from pathlib import Path

import numpy as np

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"
SMALL_FILES = ("config.toml", "summary.json", "timeseries.csv")


def collect(out_dir: str | Path, results: Path = RESULTS, names=SMALL_FILES) -> int:
    """Copy the small files (`names`) of every member under `out_dir` into `results`.

    **Returns:** the number of member folders copied."""
    out = Path(out_dir)
    count = 0
    for member in sorted(out.glob("*/scan_*/[0-9][0-9][0-9]*")):
        if not (member / "config.toml").exists():
            continue  # its packing is still being made
        target = results / member.relative_to(out)
        target.mkdir(parents=True, exist_ok=True)
        for name in names:
            if (member / name).exists():
                shutil.copy2(member / name, target / name)
            else:
                (target / name).unlink(missing_ok=True)
        count += 1
    for table in out.glob("*/sweep.csv"):
        (results / table.parent.name).mkdir(parents=True, exist_ok=True)
        shutil.copy2(table, results / table.parent.name / "sweep.csv")
    return count


def read_series(path: Path) -> dict:
    """`timeseries.csv` as numpy columns (complete rows only)."""
    with open(path) as fh:
        rows = [r for r in csv.DictReader(fh) if None not in r.values()]
    names = rows[0].keys() if rows else []
    return {k: np.array([float(r[k]) for r in rows]) for k in names}


#: the file that marks a member stopped for good (see the module docstring)
INCOMPLETE = "incomplete.txt"


def load(results: Path = RESULTS) -> list[dict]:
    """Every collected member: `config`, `summary` (or None while running), `series`,
    `incomplete` (the text of its `incomplete.txt`, or None)."""
    members = []
    for folder in sorted(results.glob("*/scan_*/[0-9][0-9][0-9]*")):
        summary = folder / "summary.json"
        members.append(dict(
            folder=str(folder.relative_to(results)),
            config=tomllib.loads((folder / "config.toml").read_text()),
            summary=json.loads(summary.read_text()) if summary.exists() else None,
            series=read_series(folder / "timeseries.csv"),
            incomplete=((folder / INCOMPLETE).read_text().strip()
                        if (folder / INCOMPLETE).exists() else None)))
    return members


def _slope(x, y, n_blocks: int = 10):
    """Least-squares slope of y(x) and its standard error from the slopes of `n_blocks`
    contiguous blocks (nan when too few samples)."""
    if len(x) < 4:
        return math.nan, math.nan
    slope = float(np.polyfit(x, y, 1)[0])
    blocks = [b for b in np.array_split(np.arange(len(x)), n_blocks) if len(b) >= 3]
    if len(blocks) < 2:
        return slope, math.nan
    each = np.array([np.polyfit(x[b], y[b], 1)[0] for b in blocks])
    return slope, float(each.std(ddof=1) / math.sqrt(len(each)))


def _block_error(y, n_blocks: int = 10) -> float:
    blocks = [b for b in np.array_split(np.asarray(y), n_blocks) if len(b)]
    if len(blocks) < 2:
        return math.nan
    means = np.array([b.mean() for b in blocks])
    return float(means.std(ddof=1) / math.sqrt(len(means)))


def member_outcome(summary: dict | None, incomplete: str | None = None) -> str:
    """`running` (no summary yet), `incomplete` (no summary, and an `incomplete.txt`), `jammed`
    (stopped by the overlap guard), `stopped` (another error) or `steady` (reached its
    travel)."""
    if summary is None:
        return "incomplete" if incomplete else "running"
    if summary.get("error"):
        return "jammed" if "overlap" in summary["error"] else "stopped"
    return "steady"


def member_row(member: dict) -> dict:
    """One row of the ladder's table (see the module docstring)."""
    c, s, ts = member["config"], member["summary"], member["series"]
    travel = c["intruder"]["velocity"] * c["run"]["dt"] * ts.get("step", np.zeros(0))
    # after the transient; a run stopped before the transient ended: its second half
    start = min(c["run"]["transient"], 0.5 * travel[-1]) if len(travel) else 0.0
    keep = travel >= start
    x, drag = travel[keep], ts.get("drag", np.zeros(0))[keep]
    slope, slope_err = _slope(x, drag)
    half = len(drag) // 2
    first, second = drag[:half], drag[half:]
    plateau = ""
    if half >= 10:
        gap = second.mean() - first.mean()
        band = 2 * math.hypot(_block_error(first), _block_error(second))
        plateau = "yes" if abs(gap) <= band else "no"
    outcome = member_outcome(s, member.get("incomplete"))
    return dict(
        folder=member["folder"], lx=c["system"]["lx"], h=c["system"]["h"],
        phi=c["system"]["phi"], seed=c["system"]["seed"], mu=c["contact"]["mu"],
        kn=c["contact"]["kn"], dumbbell_fraction=c["system"]["dumbbell_fraction"],
        grains=(s or {}).get("n_grains", ""), outcome=outcome,
        travel=float(travel[-1]) if len(travel) else 0.0,
        drag_mean=float(drag.mean()) if len(drag) else math.nan,
        drag_err=_block_error(drag) if len(drag) else math.nan,
        drag_last=float(ts["drag"][-1]) if len(travel) else math.nan,
        drag_at_1cm=(float(np.interp(0.01, travel, ts["drag"])) if len(travel)
                     and travel[-1] >= 0.01 else math.nan),
        slope=slope, slope_err=slope_err, plateau=plateau,
        contacts_mean=float(ts["n_contacts"][keep].mean()) if len(drag) else math.nan,
        wall_top=float(ts["wall_top"][keep].mean()) if len(drag) else math.nan,
        wall_bottom=float(ts["wall_bottom"][keep].mean()) if len(drag) else math.nan,
        max_overlap=float(ts["max_overlap"].max()) if len(travel) else math.nan,
        wall_time_s=(s or {}).get("wall_time_s", math.nan))


COLUMNS = ("lx x h (m)", "phi", "mu", "k_n", "dumbbells", "seed", "grains", "outcome",
           "travel (m)", "drag (N)", "drag at X = 1 cm (N)", "last drag (N)", "dF/dX (N/m)",
           "plateau", "N_c", "wall top / bottom (N/m)", "largest overlap / r")


def markdown(rows: list[dict]) -> str:
    """The table as markdown (one line per member)."""
    lines = ["| " + " | ".join(COLUMNS) + " |", "|" + "---|" * len(COLUMNS)]
    for r in rows:
        lines.append("| " + " | ".join([
            f"{r['lx']:g} x {r['h']:g}", f"{r['phi']:g}", f"{r['mu']:g}", f"{r['kn']:.3g}",
            f"{r['dumbbell_fraction']:g}", str(r["seed"]), str(r["grains"]),
            r["outcome"], f"{r['travel']:.3f}", f"{r['drag_mean']:.3g} +- {r['drag_err']:.2g}",
            f"{r['drag_at_1cm']:.3g}", f"{r['drag_last']:.3g}",
            f"{r['slope']:.3g} +- {r['slope_err']:.2g}",
            r["plateau"] or "-", f"{r['contacts_mean']:.2f}",
            f"{r['wall_top']:.3g} / {r['wall_bottom']:.3g}", f"{r['max_overlap']:.2g}"]) + " |")
    return "\n".join(lines)


def draw(members: list[dict], path: Path) -> None:
    """Drag and wall force per metre against travel, one panel pair per area fraction, a
    line per member (colour by box)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    phis = sorted({m["config"]["system"]["phi"] for m in members}) or [math.nan]
    boxes = sorted({(m["config"]["system"]["lx"], m["config"]["system"]["h"]) for m in members})
    colours = {b: plt.cm.viridis(k / max(1, len(boxes) - 1)) for k, b in enumerate(boxes)}
    fig, axes = plt.subplots(2, len(phis), figsize=(5 * len(phis), 7), squeeze=False)
    for col, phi in enumerate(phis):
        labelled = set()
        for m in members:
            c, ts = m["config"], m["series"]
            if c["system"]["phi"] != phi or not len(ts.get("x_intruder", [])):
                continue
            box = (c["system"]["lx"], c["system"]["h"])
            x = c["intruder"]["velocity"] * c["run"]["dt"] * ts["step"]
            label = None if box in labelled else f"{box[0]:g} m x walls at +-{box[1]:g} m"
            labelled.add(box)
            axes[0, col].plot(x, ts["drag"], color=colours[box], lw=0.8, label=label)
            axes[1, col].plot(x, 0.5 * (ts["wall_top"] + ts["wall_bottom"]),
                              color=colours[box], lw=0.8)
        axes[0, col].set_title(f"phi = {phi:g}, mu = 0.5, half dumbbells", fontsize=9)
        axes[0, col].set_ylabel("drag F_D (N)")
        axes[0, col].set_yscale("symlog", linthresh=1.0)
        axes[1, col].set_ylabel("wall normal force (N/m, mean of both)")
        axes[1, col].set_yscale("symlog", linthresh=10.0)
        axes[1, col].set_xlabel("intruder travel X (m)")
        if labelled:
            axes[0, col].legend(fontsize=7)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def draw_stiffness(members: list[dict], path: Path) -> None:
    """The stiffness test: drag against travel for each k_n, and the drag over k_n (an
    elastic solid collapses onto one curve)."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, figsize=(10, 3.8))
    for m in sorted(members, key=lambda m: m["config"]["contact"]["kn"]):
        c, ts = m["config"], m["series"]
        x = c["intruder"]["velocity"] * c["run"]["dt"] * ts["step"]
        kn = c["contact"]["kn"]
        axes[0].plot(x, ts["drag"], lw=0.8, label=f"k_n = {kn:.0e}")
        axes[1].plot(x, ts["drag"] / (kn / 2e9), lw=0.8)
    axes[0].set_yscale("log")
    axes[0].set_ylabel("drag F_D (N)")
    axes[1].set_ylabel("F_D / (k_n / 2e9) (N)")
    for ax in axes:
        ax.set_xlabel("intruder travel X (m)")
    axes[0].legend(fontsize=7)
    axes[0].set_title("phi = 0.82, mu = 0.5, 0.6 m x walls at +-0.3 m, seed 0", fontsize=9)
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


def main(argv: list[str]) -> None:
    if argv[:1] == ["collect"]:
        print(f"{collect(argv[1])} members copied into {RESULTS}")
    elif argv[:1] == ["table"]:
        print(markdown([member_row(m) for m in load()]))
    else:
        raise SystemExit(__doc__)


if __name__ == "__main__":
    main(sys.argv[1:])
