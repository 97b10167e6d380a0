#!/usr/bin/env bash
# The box ladder's last rung (issue 16, Part 1): the paper's 3 m x 6 m box (about 188 000
# grains), as a resumable sweep. Run it again after an interruption to continue: the packing
# resumes from its compression checkpoints, the run from its own.
#   bash run_paper.sh              seed 0 (configs/h3.0.toml)       into OUT/paper
#   SEED=1 bash run_paper.sh       seed 1 (configs/h3.0_seed1.toml) into OUT/paper_s1 (2 likewise)
# Threads: JAXGRAN_CPU_THREADS (default: every core; one run: the parallel native step).
set -uo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="${OUT:-$here/runs}"
export JAXGRAN_CPU_THREADS="${JAXGRAN_CPU_THREADS:-$(nproc)}"
if [ "${SEED:-0}" = 0 ]; then
    python -m jaxgran.cli sweep "$here/configs/h3.0.toml" --out "$out/paper" "$@"
else
    python -m jaxgran.cli sweep "$here/configs/h3.0_seed${SEED}.toml" --out "$out/paper_s${SEED}" "$@"
fi
