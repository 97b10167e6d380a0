#!/usr/bin/env bash
# The box ladder's last rung (issue 16, Part 1): the paper's 3 m x 6 m box (about 188 000
# grains), one seed, on every core of the machine (one run: the parallel native step), as a
# resumable sweep into OUT/paper. Run it again after an interruption to continue: the packing
# resumes from its compression checkpoints, the run from its own.
set -uo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="${OUT:-$here/runs}"
export JAXGRAN_CPU_THREADS="${JAXGRAN_CPU_THREADS:-$(nproc)}"
python -m jaxgran.cli sweep "$here/configs/h3.0.toml" --out "$out/paper" "$@"
