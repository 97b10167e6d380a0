#!/usr/bin/env bash
# The box ladder of issue 16 (Part 1), as resumable sweeps: run it again with the same
# arguments after an interruption and it continues (finished members skipped, checkpointed
# ones resumed). Large files stay in OUT (default studies/box_ladder/runs, not committed);
# `python studies/box_ladder/ladder.py collect OUT` copies the small results into results/.
#
#   OUT/ladder/     walls at +-0.3 m (phi 0.80, 0.82, 3 seeds) and +-0.6 m (3 seeds), mu = 0.5
#   OUT/stiffness/  one jamming box with k_n, k_t x0.1 and x10 (stiffness.sh)
#   OUT/variants/   the smallest box without friction, and at dumbbell fractions 0 and 1
#   OUT/variants_h0.6/  walls at +-0.6 m at dumbbell fractions 0 and 1
#   OUT/large/      walls at +-1.2 m: run_large.sh, beside this one on the other core
#
# Extra arguments go to every `jaxgran sweep` (e.g. --jobs 2: two members side by side).
# no -e: a sweep with jammed members (stopped by the overlap guard: a result) exits 1
set -uo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="${OUT:-$here/runs}"
export JAXGRAN_CPU_THREADS="${JAXGRAN_CPU_THREADS:-1}"
c="$here/configs"
python -m jaxgran.cli sweep "$c/h0.3.toml" --out "$out/ladder" "$@"
OUT="$out" bash "$here/stiffness.sh" "$@"
python -m jaxgran.cli sweep "$c/h0.3.toml" "$c/h0.6.toml" --out "$out/ladder" "$@"
python -m jaxgran.cli sweep "$c/h0.3.toml" "$c/h0.6.toml" "$c/h0.6_seeds.toml" --out "$out/ladder" "$@"
python -m jaxgran.cli sweep "$c/h0.3_mu0.toml" "$c/h0.3_dumbbells.toml" --out "$out/variants" "$@"
python -m jaxgran.cli sweep "$c/h0.6_dumbbells.toml" --out "$out/variants_h0.6" "$@"
python -m jaxgran.cli sweep "$c/h0.6_mu0.toml" --out "$out/variants_h0.6_mu0" "$@"
