"""Whole-process time of a short `jaxgran run`, warm and cold (issue 19's start-up), optionally
against another checkout in alternated processes.

    python benchmarks/startup.py [--pairs 8] [--cold 2] [--against /tmp/w/old]
        [--data benchmarks/data/dense_2000_phi0.8.data] [--steps 1000]
        [--out results/startup.jsonl]

Each process is `jaxgran run --set run.steps=STEPS --set run.transient=0 --quiet --set
packing.file=DATA` into a new folder, timed from outside (wall, and the user and system CPU of
the process and its children: the figure workers included). Warm: the compilation cache and
native library of `~/.cache/jaxgran` (or `JAXGRAN_CACHE_DIR`), one untimed run first.
Cold: an empty `JAXGRAN_CACHE_DIR` with the native libraries copied in (so the C++ build,
once per source and CPU, is not counted). `--against DIR` runs DIR's jaxgran (`PYTHONPATH`)
alternately with this checkout's, process by process, so that a host whose speed drifts or
flips between modes (RESULTS: the Zen 1 kind) moves both alike.

Prints a markdown table of the runs and medians; appends one JSON line to `--out`. Figures in
benchmarks/RESULTS.md ("Figures in worker processes").
"""

from __future__ import annotations

import argparse
import datetime
import json
import os
import platform
import resource
import shutil
import statistics
import subprocess
import sys
import tempfile
from pathlib import Path

HERE = Path(__file__).resolve().parent
ROOT = HERE.parent


def jaxgran_command() -> list[str]:
    """This interpreter's `jaxgran` console script (the user's entry point), else `-m`."""
    script = Path(sys.executable).with_name("jaxgran")
    return [str(script)] if script.exists() else [sys.executable, "-m", "jaxgran.cli"]


def timed_run(args: list[str], env: dict) -> dict:
    """One process: wall seconds and the CPU seconds of it and its children."""
    before = resource.getrusage(resource.RUSAGE_CHILDREN)
    start = datetime.datetime.now()
    with tempfile.TemporaryDirectory() as out:
        proc = subprocess.run(args + ["--out", out], env=env, capture_output=True, text=True)
    wall = (datetime.datetime.now() - start).total_seconds()
    after = resource.getrusage(resource.RUSAGE_CHILDREN)
    if proc.returncode:
        raise SystemExit(f"startup.py: the run failed ({proc.returncode}): "
                         f"{proc.stderr.strip().splitlines()[-1:]}")
    return dict(wall_s=wall, user_s=after.ru_utime - before.ru_utime,
                system_s=after.ru_stime - before.ru_stime)


def cold_env(env: dict) -> tuple[dict, str]:
    """`env` with an empty cache folder that holds only the native libraries."""
    folder = tempfile.mkdtemp(prefix="jaxgran-cold-")
    cache = Path(env.get("JAXGRAN_CACHE_DIR") or Path.home() / ".cache" / "jaxgran")
    for library in cache.glob("hertz_pairs-*.so"):
        shutil.copy2(library, folder)
    return dict(env, JAXGRAN_CACHE_DIR=folder), folder


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--pairs", type=int, default=8, help="warm runs of each checkout")
    ap.add_argument("--cold", type=int, default=2, help="cold runs of each checkout")
    ap.add_argument("--against", help="another checkout's root (its jaxgran/ is imported)")
    ap.add_argument("--data", default=str(HERE / "data" / "dense_2000_phi0.8.data"))
    ap.add_argument("--steps", type=int, default=1000)
    ap.add_argument("--out", default=str(HERE / "results" / "startup.jsonl"))
    a = ap.parse_args()
    if not Path(a.data).exists():
        raise SystemExit(f"startup.py: {a.data} does not exist (bench_engine.load_or_make_dense "
                         "makes the dense packings)")
    args = jaxgran_command() + ["run", "--set", f"run.steps={a.steps}", "--set",
                                "run.transient=0", "--quiet", "--set",
                                f'packing.file="{Path(a.data).resolve()}"']
    sides = {"this": str(ROOT)}
    if a.against:
        sides = {"against": str(Path(a.against).resolve()), **sides}
    envs = {name: dict(os.environ, PYTHONPATH=path) for name, path in sides.items()}
    runs: dict = {name: dict(warm=[], cold=[]) for name in sides}
    for env in envs.values():
        timed_run(args, env)  # the cache filled for this checkout's programs
    for _ in range(a.pairs):
        for name, env in envs.items():
            runs[name]["warm"].append(timed_run(args, env))
    for _ in range(a.cold):
        for name, env in envs.items():
            cold, folder = cold_env(env)
            try:
                runs[name]["cold"].append(timed_run(args, cold))
            finally:
                shutil.rmtree(folder, ignore_errors=True)
    print("| checkout | kind | wall s (in order) | median wall | median user |")
    print("|---|---|---|---|---|")
    for name, kinds in runs.items():
        for kind, rows in kinds.items():
            if rows:
                walls = " ".join(f"{r['wall_s']:.2f}" for r in rows)
                print(f"| {name} ({sides[name]}) | {kind} | {walls} | "
                      f"{statistics.median(r['wall_s'] for r in rows):.2f} | "
                      f"{statistics.median(r['user_s'] for r in rows):.2f} |")
    record = dict(date=datetime.datetime.now().isoformat(timespec="seconds"),
                  machine=platform.processor() or platform.machine(), cpu=_cpu_model(),
                  data=a.data, steps=a.steps, sides=sides, runs=runs)
    Path(a.out).parent.mkdir(parents=True, exist_ok=True)
    with open(a.out, "a") as fh:
        fh.write(json.dumps(record) + "\n")


def _cpu_model() -> str:
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                return line.split(":", 1)[1].strip()
    except OSError:
        pass
    return platform.processor()


if __name__ == "__main__":
    main()
