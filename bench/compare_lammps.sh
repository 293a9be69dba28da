#!/usr/bin/env bash
# Side-by-side soft-sphere DEM benchmark: LAMMPS (Debian package, MPI ranks) against granflow
# (rayon threads) on the four cases of ../shared/peers/dem/ (settle/dense, 20k/100k), same start
# files, same physics, same dt and step counts. Prints a Markdown table of particle-steps/s
# (LAMMPS "Loop time" against granflow summary.json timing.loop_s) and peak RSS.
#
#   WORK=/tmp/dem_work bash ../shared/peers/dem/run.sh setup prep   # once: the start files
#   bash bench/compare_lammps.sh                                    # REPEATS=1 CASES="settle dense" NS="20k 100k"
set -euo pipefail
HERE=$(cd "$(dirname "$0")/.." && pwd)
PEERS=${PEERS:-$HERE/../shared/peers/dem}
WORK=${WORK:-/tmp/dem_work}
OUT=${OUT:-/tmp/granflow_bench}
REPEATS=${REPEATS:-1}
GRANFLOW=${GRANFLOW:-$HERE/target/release/granflow}
export OMPI_MCA_mpi_yield_when_idle=1
declare -A STEPS=([settle_20k]=8000 [settle_100k]=2000 [dense_20k]=3000 [dense_100k]=600)
mkdir -p "$OUT"
echo "| case | N | cores | steps | LAMMPS loop s | LAMMPS particle-steps/s | granflow loop s | granflow particle-steps/s | ratio | LAMMPS RSS MiB | granflow RSS MiB |"
echo "|---|---|---|---|---|---|---|---|---|---|---|"
for rep in $(seq 1 "$REPEATS"); do
for case in ${CASES:-settle dense}; do
  for n in ${NS:-20k 100k}; do
    key=${case}_$n; steps=${STEPS[$key]}; natoms=$(( ${n%k} * 1000 ))
    for np in 1 2; do
      log=$OUT/lmp_${key}_np${np}_r$rep.log
      /usr/bin/time -v -o "$OUT/lmp_${key}_np${np}.time" mpirun --allow-run-as-root --bind-to none -np "$np" \
        lmp -nocite -in "$PEERS/in.bench.lmp" -var data "$WORK/$key.data" -var nsteps "$steps" -log "$log" -screen none
      lt=$(grep -m1 "Loop time" "$log" | awk '{print $4}')
      lrss=$(awk '/Maximum resident/{print $6}' "$OUT/lmp_${key}_np${np}.time")
      gdir=$OUT/gf_${key}_np${np}_r$rep
      /usr/bin/time -v -o "$OUT/gf_${key}_np${np}.time" env RAYON_NUM_THREADS=$np "$GRANFLOW" run \
        "$HERE/examples/bench/${case}-$n.toml" --set run.steps=$steps \
        --set "particles.from_lammps_data=\"$WORK/$key.data\"" --set particles.allow_overlap=true \
        --out "$gdir" 2>/dev/null
      gt=$(python3 -c "import json;print(json.load(open('$gdir/summary.json'))['timing']['loop_s'])")
      grss=$(awk '/Maximum resident/{print $6}' "$OUT/gf_${key}_np${np}.time")
      python3 - "$case" "$natoms" "$np" "$steps" "$lt" "$gt" "$lrss" "$grss" <<'PY'
import sys
case, n, np_, steps, lt, gt, lrss, grss = sys.argv[1:]
n, steps, lt, gt = int(n), int(steps), float(lt), float(gt)
lr, gr = n * steps / lt, n * steps / gt
print(f"| {case} | {n} | {np_} | {steps} | {lt:.2f} | {lr:.3e} | {gt:.2f} | {gr:.3e} | {gr/lr:.2f} | {int(lrss)/1024:.0f} | {int(grss)/1024:.0f} |")
PY
    done
  done
done
done
