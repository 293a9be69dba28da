#!/usr/bin/env bash
# Two builds of the lattice Boltzmann step and lbmpy's kernel, interleaved configuration by
# configuration (two rounds), for judging a kernel change on a noisy machine: D3Q19 periodic
# boxes, omega 1.8, plain stores (GRANFLOW_LBM_STREAM=0, no timing trial), the whole step
# (periodic ghost copy included) against lbmpy 2.0's kernel alone (AVX2 target where the
# CPU lacks AVX-512). STREAM copy (with write-allocate) at the start and the end.
#
#   cargo build --release -p granflow-fluid --example lbm_mlups
#   cp target/release/examples/lbm_mlups /tmp/mlups_before      # (the build to compare with)
#   BEFORE=/tmp/mlups_before bash bench/lbm_kernel_ab.sh "64 f64 bgk 1" "200 f32 trt 2" ...
#
# Each argument is "N PRECISION COLLISION THREADS". Needs the peer's venv (bench/compare_lbm.sh
# makes it) and /tmp/lbm_peer_bin/stream (likewise).
set -uo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
PEERS=${PEERS:-$ROOT/../shared/peers/lbm}
NOW=${NOW:-$ROOT/target/release/examples/lbm_mlups}
BEFORE=${BEFORE:?the lbm_mlups binary to compare with}
export PYSTENCILS_CACHE_DIR=/tmp/lbm_peer_cache/pystencils XDG_CACHE_HOME=/tmp/lbm_peer_cache
LBMPY_RUN=("$PEERS/lbmpy/bench_lbmpy.py")
grep -q avx512f /proc/cpuinfo || LBMPY_RUN=("$ROOT/bench/lbmpy_on_avx2.py" "$PEERS/lbmpy/bench_lbmpy.py")
granflow() { # BIN N PRECISION COLLISION THREADS
  local steps=$(python3 -c "print(max(10, int(2 * 4e7 / $2**3)))")
  GRANFLOW_LBM_STREAM=0 RAYON_NUM_THREADS=$5 "$1" d3q19 $3 $2 $steps $4 | grep -o '[0-9.]* MLUPS' | cut -d' ' -f1
}
lbmpy() { # N PRECISION COLLISION THREADS
  local dt=float64; [ $2 = f32 ] && dt=float32; local m=SRT; [ $3 = trt ] && m=TRT
  OMP_NUM_THREADS=$4 "$PEERS/.venv/bin/python" "${LBMPY_RUN[@]}" --stencil D3Q19 --method $m \
    --dtype $dt --size $1 --vectorize 1 --seconds 2 --repeats 1 2>/dev/null | grep summary |
    python3 -c "import sys, json; print(json.loads(sys.stdin.read())['mlups_median'])"
}
stream() { OMP_NUM_THREADS=$1 /tmp/lbm_peer_bin/stream 44739242 10 | awk '/^copy/ {print $3}'; }
echo "# $(date -u +%FT%TZ) STREAM copy+WA GB/s: 1 thread $(stream 1), 2 threads $(stream 2)"
for cfg in "$@"; do
  set -- $cfg
  out="$cfg:"
  for r in 1 2; do
    out="$out | before $(granflow "$BEFORE" $1 $2 $3 $4) now $(granflow "$NOW" $1 $2 $3 $4) lbmpy $(lbmpy $1 $2 $3 $4)"
  done
  echo "$out"
done
echo "# end $(date -u +%FT%TZ) STREAM copy+WA GB/s: 1 thread $(stream 1), 2 threads $(stream 2)"
