#!/usr/bin/env bash
# The stiffness test of issue 16 (Part 1) on one jamming box of the ladder (walls at +-0.3 m,
# lx = 0.6 m, phi = 0.82, mu = 0.5, seed 0): the same packing run with k_n and k_t x0.1 and
# x10. In an elastic (jammed) regime the drag at fixed travel follows k_n; in a flowing one it
# does not. The x1 run is the ladder's own member. Resumable like run.sh.
set -uo pipefail
here="$(cd "$(dirname "$0")" && pwd)"
out="${OUT:-$here/runs}"
export JAXGRAN_CPU_THREADS="${JAXGRAN_CPU_THREADS:-1}"
packing="$out/packing_h0.3_phi0.82_seed0.data"
if [ ! -f "$packing" ]; then
    # the ladder's packing (from the packing store when the ladder made it already)
    python -m jaxgran.cli pack "$here/configs/h0.3.toml" --set system.phi=0.82 \
        --set system.seed=0 --out "$packing"
fi
exec python -m jaxgran.cli sweep "$here"/configs/stiffness_x0.1.toml \
    "$here"/configs/stiffness_x10.toml --set "packing.file=\"$packing\"" \
    --out "$out/stiffness" "$@"
