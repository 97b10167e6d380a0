#!/usr/bin/env bash
# The box ladder's largest rungs (issue 16, Part 1): walls at +-1.2 m (about 60 000 grains;
# seed 0, then seeds 1 and 2),
# run beside run.sh on the other core, as a resumable sweep into OUT/large.
set -uo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="${OUT:-$here/runs}"
export JAXGRAN_CPU_THREADS="${JAXGRAN_CPU_THREADS:-1}"
python -m jaxgran.cli sweep "$here/configs/h1.2.toml" --out "$out/large" "$@"
python -m jaxgran.cli sweep "$here/configs/h1.2.toml" "$here/configs/h1.2_seeds.toml" \
    --out "$out/large" "$@"
# seed 2 on its own (h1.2_seeds.toml's seed-2 member was never finished)
python -m jaxgran.cli sweep "$here/configs/h1.2_seed2.toml" --out "$out/large_s2" "$@"
