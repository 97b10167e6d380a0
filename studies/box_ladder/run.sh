#!/usr/bin/env bash
# The box ladder of issue 16 (Part 1), as one resumable sweep: run it again with the same
# arguments after an interruption and it continues (finished members skipped, checkpointed
# ones resumed). Large files stay in OUT (default studies/box_ladder/runs, not committed);
# `python studies/box_ladder/collect.py OUT` copies the small results into results/.
set -euo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="${OUT:-$here/runs}"
export JAXGRAN_CPU_THREADS="${JAXGRAN_CPU_THREADS:-1}"
exec python -m jaxgran.cli sweep "$here"/configs/h0.3.toml "$here"/configs/h0.6.toml \
    "$here"/configs/h1.2.toml --out "$out" "$@"
