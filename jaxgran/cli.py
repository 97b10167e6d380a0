"""The `jaxgran` command. It only parses arguments and calls the Python API.

    jaxgran run [--steps N] [--velocity V] [--mu MU] [--quiet]
    jaxgran pack [CONFIG] [--set table.key=value ...] --out FILE.data [--picture FILE.png]

Until the config-file pipeline lands (SPEC §6), `run` performs a short drag run on the
built-in lattice configuration and prints the measured drag.
"""

from __future__ import annotations

import argparse
import sys
import time

import numpy as np

from .config import ConfigError
from .config import load as load_config


def _block_error(x, n_blocks=10):
    """Standard error of the mean of a correlated series by block averaging."""
    x = np.asarray(x, float)
    blocks = np.array_split(x, n_blocks)
    means = np.array([b.mean() for b in blocks if len(b)])
    return float(means.std(ddof=1) / np.sqrt(len(means))) if len(means) > 1 else float("nan")


def run(args) -> int:
    import jaxgran as jg

    atoms = jg.lattice_atoms(lx=args.lx, h=args.h, dumbbell_fraction=args.dumbbell_fraction,
                             intruder_diameter=args.diameter, speed=0.0, seed=args.seed,
                             spacing=1.0, intruder_velocity=args.velocity)
    system, state, _ = jg.from_atoms(atoms, intruder_velocity=args.velocity)
    params = jg.ContactParams(mu=args.mu)
    if not args.quiet:
        print(f"jaxgran: {system.n_mobile} grains ({system.n_bodies} dumbbells), "
              f"{system.n_walls} wall disks, intruder D = {args.diameter} m at "
              f"V = {args.velocity} m/s, mu = {args.mu}, {args.steps} steps of {args.dt} s")

    reported = [0.0]

    def progress(done, total, pieces):
        # about ten lines per run
        if args.quiet or (done < total and done / total < reported[0] + 0.1):
            return
        reported[0] = done / total
        rate = done / max(time.perf_counter() - t0, 1e-9)
        print(f"  {100 * done / total:5.1f}%  {rate:8.0f} steps/s  "
              f"{(total - done) / rate:6.1f} s left  drag {pieces[-1]['drag'][-1]:+.4g} N",
              flush=True)

    t0 = time.perf_counter()
    state, _, samples, info = jg.simulate(state, system, params, args.dt, args.steps,
                                          sample_every=args.sample_every, progress=progress)
    wall = time.perf_counter() - t0
    keep = samples["x_intruder"] >= args.transient
    drag = samples["drag"][keep]
    print(f"drag = {drag.mean():.6g} +- {_block_error(drag):.2g} N "
          f"(mean over {keep.sum()} samples after {args.transient} m of travel), "
          f"N_c = {samples['n_contacts'][keep].mean():.3g}")
    if not args.quiet:
        print(f"{args.steps} steps in {wall:.1f} s (compilation included): "
              f"{system.n_mobile * args.steps / wall:.3g} particle-steps/s, "
              f"{info.rebuilds} neighbor-list builds")
    return 0


def pack(config: dict, args) -> int:
    from .compression import PackingError
    from .lammps_data import write_data
    from .packing import make_packing

    say = (lambda text: None) if args.quiet else (lambda text: print(text, flush=True))
    try:
        atoms, record = make_packing(config, progress=say, use_store=not args.no_store)
    except PackingError as err:
        print(f"jaxgran pack: {err}", file=sys.stderr)
        return 1
    write_data(args.out, atoms, areal_density=config["grains"]["areal_density"])
    grains = int(np.sum(atoms.types <= 2) - np.sum(atoms.types == 2) // 2)
    source = "from the packing store" if record.get("from_store") else (
        f"made in {record['report']['wall_time_s']:.1f} s")
    print(f"{args.out}: {grains} grains, phi = {record['phi']:.5f}, seed {record['seed']}, "
          f"{source}; {record['homogeneity']['message']}")
    if args.picture:
        from .plots import save_packing_figure

        save_packing_figure(atoms, args.picture)
    return 0


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog="jaxgran",
        description="Differentiable 2D DEM of an intruder dragged through disks and dumbbells.")
    sub = parser.add_subparsers(dest="command", required=True)
    p = sub.add_parser("run", help="a short drag run on the built-in configuration")
    p.add_argument("--steps", type=int, default=20000, help="time steps (default 20000)")
    p.add_argument("--dt", type=float, default=2e-6, help="time step, s (default 2e-6)")
    p.add_argument("--velocity", type=float, default=0.25, help="intruder speed, m/s")
    p.add_argument("--diameter", type=float, default=0.03, help="intruder diameter, m")
    p.add_argument("--mu", type=float, default=0.5, help="friction coefficient")
    p.add_argument("--dumbbell-fraction", type=float, default=0.5)
    p.add_argument("--lx", type=float, default=0.3, help="periodic box length, m")
    p.add_argument("--h", type=float, default=0.1, help="walls at y = +-h, m")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sample-every", type=int, default=100)
    p.add_argument("--transient", type=float, default=0.002,
                   help="intruder travel discarded before averaging, m")
    p.add_argument("--quiet", action="store_true", help="print only the result")
    p = sub.add_parser(
        "pack", help="make the packing a config asks for and write it as a LAMMPS data file",
        description="Make the packing of CONFIG (random insertion, then compression and "
        "relaxation for phi above packing.insert_phi), check its homogeneity (regenerating "
        "with the next seed up to packing.retries times), keep it in the packing store and "
        "write it as a LAMMPS data file (atom_style hybrid sphere molecular).")
    p.add_argument("config", nargs="?", help="TOML config (default: the built-in one)")
    p.add_argument("--set", action="append", default=[], metavar="TABLE.KEY=VALUE",
                   help="override one config entry (repeatable), e.g. --set system.phi=0.43")
    p.add_argument("--out", required=True, help="the LAMMPS data file to write")
    p.add_argument("--picture", help="also draw the packing (PNG), as the paper's Fig. 1")
    p.add_argument("--no-store", action="store_true",
                   help="neither read nor write the packing store")
    p.add_argument("--quiet", action="store_true", help="print only the result")
    args = parser.parse_args(argv)
    if args.command == "pack":
        try:
            config = load_config(args.config, args.set)
        except ConfigError as err:
            parser.error(str(err))
        return pack(config, args)
    if args.command == "run":
        problems = []
        if args.steps <= 0 or args.steps % args.sample_every:
            problems.append(f"--steps must be a positive multiple of --sample-every "
                            f"({args.sample_every}), got {args.steps}")
        if not 0 < args.dt <= 1e-4:
            problems.append(f"--dt must be in (0, 1e-4] s, got {args.dt}")
        if not 0 <= args.dumbbell_fraction <= 1:
            problems.append(f"--dumbbell-fraction must be in [0, 1], got "
                            f"{args.dumbbell_fraction}")
        if args.mu < 0:
            problems.append(f"--mu must be >= 0, got {args.mu}")
        if not 0 < args.diameter < 2 * args.h - 0.03:
            problems.append(f"--diameter must be in (0, 2h - 0.03) m, got {args.diameter}")
        if problems:
            parser.error("; ".join(problems))
        return run(args)
    return 1


if __name__ == "__main__":
    sys.exit(main())
