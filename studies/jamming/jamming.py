"""The mixture's jamming point (issue 16, Part 1): contact number and pressure against phi
along the packing protocol's compression, for dumbbell fractions 0, 0.5, 1, friction
mu = 0 and 0.5, several seeds.

Each case is the packing protocol of `jaxgran.packing.generate` (insertion at
`packing.insert_phi` = 0.45 in a taller channel, affine compression of walls and grain
heights at `packing.strain_rate`, background damping `packing.viscous`, intruder of
D = 0.05 m held at the origin) with the defaults of `configs/default.toml` except the box
(lx = 0.4 m, target walls at +-0.15 m for phi = 0.86, ~1 270 grains) and `packing.mu`. The
compression is recorded through `compress(on_chunk=...)`, every 2nd chunk of 100 steps above
phi = 0.74 (every 10th below): the contacts of the step's last force evaluation, the pressure,
the largest overlap.

Quench probes: at each phi of `PROBES` a copy of the state is relaxed at fixed walls with the
same damping for 1000 + 1000 steps and measured after each (the compression goes on from the
unquenched state). A probe is jammed when its pressure stays above `P_STAR` x kn d (2 N/m),
does not drain below `DECAY` of its value after the first 1000 steps, and is held by a
backbone: the k-core (k = 3 without friction, 2 with) holds half the grains or more. phi_J
lies between the last unjammed probe and the first jammed one; the Hertz fit (p^(2/3) linear
in phi over the 4 lowest jammed probes, extrapolated to p = 0) is used where it falls in
that bracket, else the bracket's middle.

The protocol pauses the compression while the largest overlap exceeds
`packing.overlap_limit` (0.02 of a radius); a packing that holds such an overlap at rest is
jammed, and the protocol would end with "the packing jammed at phi = ..." at that phi (the
gap no longer shrinks while it waits). The case is stopped when the protocol has held it
there for `STALL_CHUNKS` chunks; that phi is `phi_reached` (the protocol's stop).

    JAXGRAN_CPU_THREADS=1 nice -n 10 python studies/jamming/jamming.py            # all cases
    python studies/jamming/jamming.py --rate 2.5 --fractions 0.5 --mu 0 --seeds 0  # slower
    python studies/jamming/jamming.py --summarize                                  # table, figure

Finished cases (`results/<case>.json`) are skipped; every case writes its trace
(`results/<case>.csv`) and summary as it finishes. `--summarize` (also run at the end of a
run) writes `results/phi_j.csv`, `results/summary.json` and `jamming.png` from the results
alone.

Per record (one row of the trace):
- `phi`: eq. (3) of the paper at the current wall gap,
- `z_all`: contacts per grain, grains as bodies (a dumbbell's contacts are its lobes'
  contacts with other bodies, so both lobes touching one disk count 2), contacts with the
  walls and the intruder included (they hold the grain); `z_nr2`, `rattlers2`: the same over
  the grains left after removing, repeatedly, grains with fewer than 2 contacts (contacts with
  removed grains no longer count), and the fraction removed; `z_nr3`, `rattlers3`: the same
  with 3 (d + 1, the usual frictionless-disk criterion),
- `p_virial`: the grains' contact pressure `sum_i (r_ij . F_ij) / 2 / A` over the free area
  `A = lx (2h - w) - pi R^2` (N/m), i.e. the sum of the per-particle stresses
  (`stress.virial_from_contacts`) of disks and lobes over the area; `p_wall`: the mean of the
  grains' normal force on the two walls per unit length (`analysis.wall_forces`, N/m),
- `max_overlap` (of the smaller radius), `ke_per_grain` (J), `compressed` (0 for a chunk the
  protocol paused).
"""

from __future__ import annotations

import argparse
import csv
import dataclasses
import json
import math
import os
import sys
import time
from pathlib import Path

HERE = Path(__file__).resolve().parent
RESULTS = HERE / "results"

LX = 0.4  # m
H_FINAL = 0.15  # m: target walls for PHI_FINAL
PHI_FINAL = 0.86
D_INTRUDER = 0.05  # m
DENSE_FROM = 0.74  # record every chunk from here on, every 5th below
#: quench probes: at each of these phi a copy of the state is relaxed at fixed walls
#: (compression stopped, same damping) for QUENCH steps and measured; the compression goes on
#: from the unquenched state
PROBES = (0.78, 0.79, 0.80, 0.805, 0.81, 0.815, 0.82, 0.825, 0.83, 0.835, 0.84, 0.845, 0.85,
          0.86)
#: with friction the protocol stops near 0.74-0.79: probes from 0.70 (added after seeds 0 and 1
#: had run with PROBES only, which mostly missed the frictional range)
PROBES_FRICTION = (0.70, 0.72, 0.73, 0.74, 0.75, 0.76, 0.77, 0.78, 0.79, 0.80)
QUENCH = (1000, 1000)  # steps: measured after the first and after both
FRICTION_PROBES = True  # --old-probes: PROBES also with friction (as seeds 0, 1 ran)
DECAY = 0.1  # a probe whose pressure falls below DECAY x its first value is unjammed
BACKBONE = 0.5  # fraction of grains in the k-core that a jammed probe needs
P_STAR = 1e-7  # p / (kn d) below which a quenched packing counts as unjammed (2 N/m here)
STALL_CHUNKS = 30  # stop a case paused by the overlap limit this many chunks in a row


class Stalled(Exception):
    """Raised from the hook: the protocol has held the compression at its overlap limit for
    STALL_CHUNKS chunks (a jammed packing that it can only wait on)."""


def case_name(fraction, mu, rate, seed):
    return f"f{fraction:g}_mu{mu:g}_rate{rate:g}_seed{seed}"


# ----------------------------------------------------------------------------- recording

def _recorder():
    import jax
    import jax.numpy as jnp

    from jaxgran.analysis import wall_forces
    from jaxgran.contacts import sampled_contacts
    from jaxgran.observables import largest_overlap
    from jaxgran.state import kinetic_energy
    from jaxgran.stress import virial_from_contacts

    @jax.jit
    def measure(state, system, lists, params, dt):
        c = sampled_contacts(state, system, lists, params, dt)
        virial = virial_from_contacts(c, system)["grain"][: system.n_mobile]
        walls = wall_forces(c, state.particles.position, system)
        return dict(pair_i=c.pair_i, pair_j=c.pair_j, touching=c.touching,
                    intruder_neighbors=c.intruder_neighbors,
                    intruder_touching=c.intruder_touching,
                    virial_sum=-0.5 * jnp.sum(virial[:, 0, 0] + virial[:, 1, 1]),
                    p_wall=0.5 * (walls["wall_top"] + walls["wall_bottom"]),
                    max_overlap=largest_overlap(state, system, lists),
                    kinetic_energy=kinetic_energy(state, system))

    return measure


def _body_of(system):
    """Body index of every particle row (disks, then dumbbells); -1 for walls and padding."""
    import numpy as np

    n, nb, nm = system.n_disks, system.n_bodies, system.n_mobile
    body = np.full(system.n_particles + 1, -1, np.int64)
    body[:n] = np.arange(n)
    body[n:nm] = n + (np.arange(2 * nb) // 2)
    return body


def contact_numbers(m, body, n_grains):
    """Contacts per grain (all, and over non-rattlers for thresholds 2 and 3)."""
    import numpy as np

    i, j = np.asarray(m["pair_i"]), np.asarray(m["pair_j"])
    touching = np.asarray(m["touching"])
    n = len(body) - 1
    i, j = np.minimum(i, n), np.minimum(j, n)
    bi, bj = body[i], body[j]
    t = touching & ((bi >= 0) | (bj >= 0))
    gg = t & (bi >= 0) & (bj >= 0) & (bi != bj)  # grain-grain contact points
    fixed = np.zeros(n_grains, np.int64)  # contacts with walls and the intruder
    wall = t & ((bi >= 0) ^ (bj >= 0))
    np.add.at(fixed, np.where(bi[wall] >= 0, bi[wall], bj[wall]), 1)
    k = np.minimum(np.asarray(m["intruder_neighbors"]), n)
    it = np.asarray(m["intruder_touching"]) & (body[k] >= 0)
    np.add.at(fixed, body[k][it], 1)
    a, b = bi[gg], bj[gg]
    counts = fixed.copy()
    np.add.at(counts, a, 1)
    np.add.at(counts, b, 1)
    out = dict(z_all=counts.mean())
    for threshold in (2, 3):
        alive = np.ones(n_grains, bool)
        while True:
            live = alive[a] & alive[b]
            c = fixed.copy()
            np.add.at(c, a[live], 1)
            np.add.at(c, b[live], 1)
            drop = alive & (c < threshold)
            if not drop.any():
                break
            alive &= ~drop
        out[f"z_nr{threshold}"] = float(c[alive].mean()) if alive.any() else 0.0
        out[f"rattlers{threshold}"] = 1.0 - alive.mean()
    return out


# ----------------------------------------------------------------------------- one case

FIELDS = ("steps", "phi", "h", "compressed", "z_all", "z_nr2", "rattlers2", "z_nr3",
          "rattlers3", "p_virial", "p_wall", "max_overlap", "ke_per_grain")


def run_case(fraction, mu, rate, seed, log=print):
    import numpy as np

    from jaxgran import config as cfg
    from jaxgran.compression import PackingError, compress
    from jaxgran.contact import ContactParams
    from jaxgran.packing import (grain_area_fraction, insertion_height, protocol_of,
                                 random_insertion)
    from jaxgran.simulation import simulate

    config = cfg.load(overrides=[f"system.lx={LX}", f"system.h={H_FINAL}",
                                 f"system.phi={PHI_FINAL}",
                                 f"system.dumbbell_fraction={fraction}",
                                 f"intruder.diameter={D_INTRUDER}", f"packing.mu={mu}",
                                 f"packing.strain_rate={rate}", f"system.seed={seed}"])
    s, g, c, p = config["system"], config["grains"], config["contact"], config["packing"]
    protocol = protocol_of(config)
    h0 = insertion_height(LX, H_FINAL, PHI_FINAL, p["insert_phi"], D_INTRUDER)
    loose = random_insertion(LX, h0, p["insert_phi"], dumbbell_fraction=fraction,
                             intruder_diameter=D_INTRUDER, seed=seed,
                             disk_diameter=g["disk_diameter"], lobe_diameter=g["lobe_diameter"],
                             polydispersity=s["polydispersity"])
    contact = ContactParams(kn=c["kn"], kt=c["kt"], gamma_n=c["gamma_n"], gamma_t=c["gamma_t"])
    measure = _recorder()
    rows, cache, calls = [], {}, [0]

    def on_chunk(state, system, lists, params, info):
        calls[0] += 1
        if "body" not in cache:
            cache["body"] = _body_of(system)
        if calls[0] % (2 if info["phi"] >= DENSE_FROM else 10):
            return
        m = measure(state, system, lists, params, protocol.dt)
        area = system.lx * 2 * (info["h"] - 0.005) - math.pi * float(system.intruder_radius) ** 2
        row = dict(steps=info["steps"], phi=info["phi"], h=info["h"],
                   compressed=int(info["compressed"]),
                   **contact_numbers(m, cache["body"], system.n_grains),
                   p_virial=float(m["virial_sum"]) / area, p_wall=float(m["p_wall"]),
                   max_overlap=float(m["max_overlap"]),
                   ke_per_grain=float(m["kinetic_energy"]) / system.n_grains)
        rows.append(row)
        if len(rows) % 50 == 0:
            log(f"  phi {row['phi']:.4f} z_nr2 {row['z_nr2']:.2f} p {row['p_virial']:.3g} N/m "
                f"overlap {row['max_overlap']:.2g}")

    def probe(state, system, lists, params, info):
        """Relax a copy of the state at fixed walls and measure it."""
        out = dict(phi=info["phi"], steps=info["steps"])
        t = time.perf_counter()
        for k, n in enumerate(QUENCH):
            state, lists, _, _ = simulate(state, system, params, protocol.dt, n,
                                          sample_every=100, lists=lists, setup=False)
            m = measure(state, system, lists, params, protocol.dt)
            area = system.lx * 2 * (info["h"] - 0.005) - math.pi * float(
                system.intruder_radius) ** 2
            z = contact_numbers(m, cache["body"], system.n_grains)
            out.update({f"{key}_q{k + 1}": v for key, v in z.items()})
            out[f"p_virial_q{k + 1}"] = float(m["virial_sum"]) / area
            out[f"p_wall_q{k + 1}"] = float(m["p_wall"])
            out[f"max_overlap_q{k + 1}"] = float(m["max_overlap"])
            out[f"ke_per_grain_q{k + 1}"] = float(m["kinetic_energy"]) / system.n_grains
        out["probe_time_s"] = time.perf_counter() - t
        probes.append(out)
        log(f"  probe phi {out['phi']:.4f}: p {out['p_virial_q1']:.3g} -> "
            f"{out['p_virial_q2']:.3g} N/m, z_nr3 {out['z_nr3_q2']:.2f}, rattlers3 "
            f"{out['rattlers3_q2']:.2f}, overlap {out['max_overlap_q2']:.2g}")

    probes, stall = [], [0]
    todo = list(PROBES_FRICTION if (mu > 0 and FRICTION_PROBES) else PROBES)

    def hook(state, system, lists, params, info):
        on_chunk(state, system, lists, params, info)
        while todo and info["phi"] >= todo[0]:
            while len(todo) > 1 and info["phi"] >= todo[1]:
                todo.pop(0)  # passed several at once (does not happen at these rates)
            todo.pop(0)
            probe(state, system, lists, params, info)
        stall[0] = stall[0] + 1 if info["max_overlap"] > protocol.overlap_limit else 0
        if stall[0] >= STALL_CHUNKS:
            raise Stalled(f"held at packing.overlap_limit = {protocol.overlap_limit} for "
                          f"{STALL_CHUNKS} chunks at phi = {info['phi']:.4f} (overlap "
                          f"{info['max_overlap']:.3g}, kinetic energy "
                          f"{info['kinetic_energy'] / system.n_grains:.2g} J per grain)")

    t0 = time.perf_counter()
    outcome, message, report, final_phi = "reached target", "", {}, None
    try:
        atoms, report = compress(loose, H_FINAL, protocol, contact,
                                 areal_density=g["areal_density"], inertia=g["inertia"],
                                 on_chunk=hook)
        final_phi = grain_area_fraction(atoms, H_FINAL)
    except PackingError as err:
        message = str(err)
        outcome = "jammed" if "jammed at phi" in message else "failed"
    except Stalled as err:
        message = str(err)
        outcome = "stalled at overlap limit"
    wall = time.perf_counter() - t0
    types = np.asarray(loose.types)
    n_disks, n_lobes = int(np.sum(types == 1)), int(np.sum(types == 2))
    summary = dict(case=case_name(fraction, mu, rate, seed), dumbbell_fraction=fraction, mu=mu,
                   strain_rate=rate, seed=seed, lx=LX, h_target=H_FINAL, phi_target=PHI_FINAL,
                   insertion_h=h0, intruder_diameter=D_INTRUDER, n_grains=n_disks + n_lobes // 2,
                   n_disks=n_disks, n_dumbbells=n_lobes // 2, outcome=outcome, message=message,
                   phi_reached=rows[-1]["phi"] if rows else None, final_phi=final_phi,
                   protocol=dataclasses.asdict(protocol), contact=c,
                   report={k: v for k, v in report.items() if isinstance(v, (int, float))},
                   wall_time_s=wall, probe_time_s=sum(q["probe_time_s"] for q in probes),
                   records=len(rows), probes_phi=[q["phi"] for q in probes],
                   compression_steps=rows[-1]["steps"] if rows else 0,
                   paused_chunks=sum(1 - r["compressed"] for r in rows if r["phi"] >= DENSE_FROM))
    if outcome == "jammed":
        summary["protocol_jam_phi"] = float(message.split("jammed at phi = ")[1].split()[0])
    summary.update(estimates(probes, c["kn"], g["disk_diameter"], mu))
    return rows, probes, summary


# ----------------------------------------------------------------------------- estimates

def estimates(probes, kn, d, mu=0.0):
    """phi_J of one case from its quench probes (the state after both quench stages):
    the bracket (the last probe below `P_STAR` before the run of probes above it, and the
    first above), and the Hertz fit: p ~ (phi - phi_J)^(3/2), so p^(2/3) is linear in phi
    above jamming; fitted to the jammed probes, it gives phi_J where it reaches zero. Also
    the contact numbers of the first jammed probe."""
    import numpy as np

    if not probes:
        return {}
    phi = np.array([q["phi"] for q in probes])
    p = np.array([q["p_virial_q2"] for q in probes]) / (kn * d)
    p1 = np.array([q["p_virial_q1"] for q in probes]) / (kn * d)
    # jammed: a pressure that the quench leaves above the threshold and does not drain away,
    # held by a backbone: the k-core (k = 3 = d + 1 without friction, 2 with) holds at least
    # BACKBONE of the grains
    k_core = 3 if mu == 0 else 2
    core = 1 - np.array([float(q[f"rattlers{k_core}_q2"]) for q in probes])
    jammed = (p >= P_STAR) & (p >= DECAY * p1) & (core >= BACKBONE)
    out = dict(jammed_probes=int(jammed.sum()), backbone_k=k_core)
    if not jammed[-1]:
        out["phi_j_lo"] = float(phi[-1])  # never jammed up to the last probe
        return out
    k = len(p) - 1
    while k > 0 and jammed[k - 1]:
        k -= 1
    out["phi_j_hi"] = float(phi[k])
    if k > 0:
        out["phi_j_lo"] = float(phi[k - 1])
    for key in ("z_all", "z_nr2", "z_nr3", "rattlers2", "rattlers3"):
        out[f"{key}_first_jammed"] = float(probes[k][f"{key}_q2"])
    sel = np.arange(len(p)) >= k
    if sel.sum() >= 2:
        slope, icept = np.polyfit(phi[sel][:4], p[sel][:4] ** (2 / 3), 1)  # the 4 lowest
        if slope > 0:
            out["phi_j_fit"] = float(-icept / slope)
            out["fit_points"] = int(min(4, sel.sum()))
    lo = out.get("phi_j_lo", phi[0])
    fit = out.get("phi_j_fit")
    # the estimate: the fit where it lies inside the bracket, else the bracket's middle
    out["phi_j"] = float(fit if fit is not None and lo <= fit <= out["phi_j_hi"]
                         else 0.5 * (lo + out["phi_j_hi"]))
    return out


# ----------------------------------------------------------------------------- summary

def summarize():
    import numpy as np

    summaries = [json.loads(f.read_text()) for f in sorted(RESULTS.glob("f*_seed*.json"))]
    for s in summaries:  # the estimates again, from the probes as written
        probes = [{k: (float(v) if k != "phi" else float(v)) for k, v in q.items()}
                  for q in csv.DictReader(open(RESULTS / f"{s['case']}_probes.csv"))]
        for key in [k for k in s if k.startswith(("phi_j", "z_", "rattlers", "fit_", "jammed_"))]:
            del s[key]
        s.update(estimates(probes, s["contact"]["kn"], 0.01, s["mu"]))
    groups = {}
    for s in summaries:
        groups.setdefault((s["dumbbell_fraction"], s["mu"], s["strain_rate"]), []).append(s)
    table = []
    for (fraction, mu, rate), members in sorted(groups.items()):
        row = dict(dumbbell_fraction=fraction, mu=mu, strain_rate=rate, seeds=len(members))
        for key in ("phi_j", "phi_j_lo", "phi_j_hi", "phi_j_fit", "protocol_jam_phi",
                    "phi_reached", "z_all_first_jammed", "z_nr2_first_jammed", "z_nr3_first_jammed",
                    "rattlers2_first_jammed", "rattlers3_first_jammed", "wall_time_s",
                    "probe_time_s", "paused_chunks", "compression_steps", "n_grains"):
            values = [m[key] for m in members if m.get(key) is not None]
            row[f"{key}_mean"] = float(np.mean(values)) if values else None
            row[f"{key}_sd"] = float(np.std(values, ddof=1)) if len(values) > 1 else None
            row[f"{key}_n"] = len(values)
        row["outcomes"] = ";".join(sorted({m["outcome"] for m in members}))
        table.append(row)
    if table:
        with open(RESULTS / "phi_j.csv", "w", newline="") as f:
            writer = csv.DictWriter(f, fieldnames=list(table[0]))
            writer.writeheader()
            writer.writerows(table)
    (RESULTS / "summary.json").write_text(json.dumps(
        dict(table=table, total_wall_time_s=sum(s["wall_time_s"] for s in summaries),
             cases=len(summaries)), indent=1))
    figure(summaries)
    return table


def figure(summaries):
    """z and p against phi: thin lines the compression's records (dynamic), markers the
    quench probes (static); one line per seed; dashed verticals each case's phi_J."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    import numpy as np

    colours = {0.0: "tab:blue", 0.5: "tab:green", 1.0: "tab:red"}
    fig, axes = plt.subplots(2, 2, figsize=(12, 8.5))
    labelled = set()
    for s in summaries:
        col = 0 if s["mu"] == 0 else 1
        colour = colours.get(s["dumbbell_fraction"], "k")
        slow = s["strain_rate"] != 5.0
        rows = list(csv.DictReader(open(RESULTS / f"{s['case']}.csv")))
        probes = list(csv.DictReader(open(RESULTS / f"{s['case']}_probes.csv")))
        zkey = "z_nr3" if s["mu"] == 0 else "z_nr2"
        label = None
        group = (s["mu"], s["dumbbell_fraction"], slow)
        if group not in labelled and probes and "phi" in probes[0]:
            labelled.add(group)
            label = f"f = {s['dumbbell_fraction']:g}" + (
                f", rate {s['strain_rate']:g}/s" if slow else "")
        if rows:
            phi = np.array([float(r["phi"]) for r in rows])
            axes[0, col].plot(phi, [float(r[zkey]) for r in rows], color=colour, lw=0.4,
                              alpha=0.35 if not slow else 0.6, ls=":" if slow else "-")
            p = np.array([float(r["p_virial"]) for r in rows])
            axes[1, col].plot(phi, np.where(p > 0, p, np.nan), color=colour, lw=0.4,
                              alpha=0.35 if not slow else 0.6, ls=":" if slow else "-")
        if probes and "phi" in probes[0]:
            phi = np.array([float(q["phi"]) for q in probes])
            marker = "s" if slow else "o"
            face = "none" if slow else colour
            axes[0, col].plot(phi, [float(q[f"{zkey}_q2"]) for q in probes], marker=marker,
                              ms=3.5, color=colour, mfc=face, lw=0.8, label=label)
            p = np.array([float(q["p_virial_q2"]) for q in probes])
            axes[1, col].plot(phi, np.where(p > 0, p, np.nan), marker=marker, ms=3.5,
                              color=colour, mfc=face, lw=0.8)
        if s.get("phi_j"):
            for ax in axes[:, col]:
                ax.axvline(s["phi_j"], color=colour, lw=0.5, ls="--")
        if s.get("phi_reached"):
            axes[1, col].plot([s["phi_reached"]], [3e4], marker="v", color=colour, ms=5)
    for col, mu in enumerate((0.0, 0.5)):
        axes[0, col].set_title(f"compression with packing.mu = {mu:g} (rate 5/s unless "
                               "marked)", fontsize=10)
        k_core = 3 if mu == 0 else 2
        axes[0, col].set_ylabel(f"z over non-rattlers (k-core, k = {k_core}), grains as bodies")
        axes[1, col].set_ylabel("contact pressure p (N/m)")
        axes[1, col].set_yscale("log")
        axes[1, col].set_ylim(1e-2, 6e4)
        axes[1, col].set_xlabel("phi (eq. 3)")
        axes[1, col].axhline(P_STAR * 2e9 * 0.01, color="grey", lw=0.5)
        for ax in axes[:, col]:
            for ref in (0.77, 0.80, 0.82):
                ax.axvline(ref, color="k", lw=0.3, alpha=0.6)
            ax.set_xlim(0.69, 0.87)
        axes[0, col].set_ylim(2.5, 6.5)
        axes[0, col].legend(fontsize=8, loc="upper left")
        for ref, text in ((4, "iso, frictionless disks"), (6, "iso, frictionless dumbbells"),
                          (3, "iso, mu -> inf")):
            axes[0, col].axhline(ref, color="grey", lw=0.4, ls="--")
            axes[0, col].text(0.86, ref + 0.04, text, fontsize=7, color="grey", ha="right")
    fig.suptitle("jaxgran packing protocol, lx = 0.4 m, walls to +-0.15 m, D = 0.05 m, rate 5/s. "
                 "Thin lines: records along the compression (dynamic); markers: quench probes\n"
                 "(2000 steps at fixed walls), one line per seed; dashed: each seed's phi_J; "
                 "triangles: where the protocol stops (overlap limit); grey: p threshold; "
                 "black: 0.77, 0.80, 0.82", fontsize=8)
    fig.tight_layout()
    fig.savefig(HERE / "jamming.png", dpi=120)
    plt.close(fig)


# ----------------------------------------------------------------------------- main

def write_csv(path, rows, fields=None):
    fields = fields or (list(rows[0]) if rows else ["phi"])
    tmp = path.with_name(path.name + ".tmp")
    with open(tmp, "w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=fields)
        writer.writeheader()
        for r in rows:
            writer.writerow({k: (f"{v:.6g}" if isinstance(v, float) else v)
                             for k, v in r.items()})
    os.replace(tmp, path)


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--fractions", type=float, nargs="+", default=[0.0, 0.5, 1.0])
    parser.add_argument("--mu", type=float, nargs="+", default=[0.0, 0.5])
    parser.add_argument("--seeds", type=int, nargs="+", default=[0, 1, 2])
    parser.add_argument("--rate", type=float, default=5.0)
    parser.add_argument("--summarize", action="store_true", help="only the table and figure")
    args = parser.parse_args(argv)
    RESULTS.mkdir(parents=True, exist_ok=True)
    if not args.summarize:
        import jaxgran

        jaxgran.setup()  # float64 and JAXGRAN_CPU_THREADS, before the first array
        for seed in args.seeds:
            for mu in args.mu:
                for fraction in args.fractions:
                    name = case_name(fraction, mu, args.rate, seed)
                    if (RESULTS / f"{name}.json").exists():
                        print(f"{name}: done, skipped")
                        continue
                    print(f"{name}: running", flush=True)
                    rows, probes, summary = run_case(fraction, mu, args.rate, seed,
                                                     log=lambda t: print(t, flush=True))
                    write_csv(RESULTS / f"{name}_probes.csv", probes)
                    write_csv(RESULTS / f"{name}.csv", rows, FIELDS)
                    tmp = RESULTS / f"{name}.json.tmp"
                    tmp.write_text(json.dumps(summary, indent=1))
                    os.replace(tmp, RESULTS / f"{name}.json")  # the json marks it finished
                    print(f"{name}: {summary['outcome']} at phi {summary['phi_reached']:.4f}, "
                          f"phi_J {summary.get('phi_j')} (bracket {summary.get('phi_j_lo')} - "
                          f"{summary.get('phi_j_hi')}, fit {summary.get('phi_j_fit')}), "
                          f"{summary['wall_time_s']:.0f} s", flush=True)
    for row in summarize():
        print(row)


if __name__ == "__main__":
    sys.exit(main())
