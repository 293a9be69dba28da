#!/usr/bin/env bash
# Side-by-side lattice Boltzmann throughput in one sitting: granflow (examples/bench/
# lbm-d3q19-128.toml, lbm-d2q9-2048.toml), lbmpy 2.0 (AVX-512 kernel only, without its ghost
# copy; its AVX2 kernel on CPUs without AVX-512) and the plain C kernel of
# ../shared/peers/lbm, plus that folder's STREAM program for the roofline (copy incl.
# write-allocate / 3QS, 1 and 2 threads; and the in-place bound copy+WA / 2QS, the traffic of
# granflow's in-place AA steps, which read every line before writing it). Periodic boxes,
# omega 1.8.
# Prints a Markdown table of MLUPS per configuration and thread count.
#
#   bash bench/compare_lbm.sh            # SECS=4 per run; SIZES="64 128 200"; THREADS="1 2"
set -uo pipefail
ROOT=$(cd "$(dirname "$0")/.." && pwd)
PEERS=${PEERS:-$ROOT/../shared/peers/lbm}
GRANFLOW=${GRANFLOW:-$ROOT/target/release/granflow}
SECS=${SECS:-4}
SIZES=${SIZES:-64 128 200}
THREADS=${THREADS:-1 2}
OUT=${OUT:-/tmp/granflow_lbm_bench}
BIN=/tmp/lbm_peer_bin
PY=$PEERS/.venv/bin/python
export PYSTENCILS_CACHE_DIR=/tmp/lbm_peer_cache/pystencils XDG_CACHE_HOME=/tmp/lbm_peer_cache
mkdir -p "$OUT" "$BIN"
if [ ! -x "$PY" ]; then python3 -m venv "$PEERS/.venv" && "$PEERS/.venv/bin/pip" install -q lbmpy==2.0 pystencils==2.0 py-cpuinfo; fi
[ -x "$BIN/stream" ] || gcc -O3 -march=native -fopenmp "$PEERS/stream/stream.c" -o "$BIN/stream"
[ -x "$BIN/lbm_d3q19_f64" ] || BIN=$BIN "$PEERS/cref/build.sh" >/dev/null
ROWS=$OUT/rows.tsv; : > "$ROWS"

granflow() {  # granflow CASE CELLS N_CELLS PRECISION COLLISION THREADS
  local steps=$(python3 -c "print(max(10, int(${SECS} * 4e7 / $3)))")
  RAYON_NUM_THREADS=$6 "$GRANFLOW" run "$ROOT/$1" --out "$OUT/run" --set "grid.cells=$2" \
    --set "fluid.precision=\"$4\"" --set "fluid.collision=\"$5\"" --set run.steps=$steps >/dev/null 2>&1
  python3 -c "import json; print(round(json.load(open('$OUT/run/summary.json'))['timing']['mlups'], 1))"
  rm -rf "$OUT/run"
}
# the peer script compiles lbmpy's AVX-512 kernel; on a CPU without AVX-512 a wrapper hands
# pystencils its AVX (AVX2-width) target instead
LBMPY_RUN=("$PEERS/lbmpy/bench_lbmpy.py")
grep -q avx512f /proc/cpuinfo || LBMPY_RUN=("$ROOT/bench/lbmpy_on_avx2.py" "$PEERS/lbmpy/bench_lbmpy.py")
lbmpy() {  # lbmpy STENCIL METHOD DTYPE SIZE THREADS
  OMP_NUM_THREADS=$5 "$PY" "${LBMPY_RUN[@]}" --stencil $1 --method $2 --dtype $3 --size $4 \
    --vectorize 1 --seconds $SECS --repeats 1 2>/dev/null | python3 -c "
import sys, json
rows = [json.loads(l) for l in sys.stdin if l.startswith('{')]
s = [r for r in rows if r.get('summary')] or rows
print(s[-1].get('mlups_median', s[-1].get('mlups')))"
}
cref() {  # cref BINARY SIZE THREADS
  OMP_NUM_THREADS=$3 "$BIN/$1" $2 $SECS 1 | python3 -c "
import sys, json
rows = [json.loads(l) for l in sys.stdin if l.startswith('{')]
print([r for r in rows if r.get('summary')][-1]['mlups_median'])"
}
stream_bw() {  # copy GB/s incl. write-allocate, THREADS
  OMP_NUM_THREADS=$1 "$BIN/stream" 44739242 10 | awk '/^copy/ {print $3}'
}

echo "# $(date -u +%FT%TZ) $(uptime)" | tee -a "$ROWS"
for t in $THREADS; do echo -e "stream\t$t\t$(stream_bw $t)" | tee -a "$ROWS"; done
for t in $THREADS; do
  for n in $SIZES; do
    for p in f64 f32; do
      dt=float64; [ $p = f32 ] && dt=float32
      for c in bgk trt; do
        m=SRT; [ $c = trt ] && m=TRT
        g=$(granflow examples/bench/lbm-d3q19-128.toml "[$n,$n,$n]" $((n*n*n)) $p $c $t)
        l=$(lbmpy D3Q19 $m $dt $n $t)
        r=-; [ $c = bgk ] && [ $n = 128 ] && r=$(cref lbm_d3q19_$p $n $t)
        echo -e "D3Q19\t$n\t$p\t$c\t$t\t$g\t$l\t$r" | tee -a "$ROWS"
      done
    done
  done
  for p in f64 f32; do
    dt=float64; [ $p = f32 ] && dt=float32
    for c in bgk trt; do
      m=SRT; [ $c = trt ] && m=TRT
      g=$(granflow examples/bench/lbm-d2q9-2048.toml "[2048,2048]" $((2048*2048)) $p $c $t)
      l=$(lbmpy D2Q9 $m $dt 2048 $t)
      r=-; [ $c = bgk ] && r=$(cref lbm_d2q9_$p 2048 $t)
      echo -e "D2Q9\t2048\t$p\t$c\t$t\t$g\t$l\t$r" | tee -a "$ROWS"
    done
  done
done
echo "# end $(date -u +%FT%TZ) $(uptime)" | tee -a "$ROWS"
python3 - "$ROWS" <<'PY'
import sys
rows = [l.rstrip('\n').split('\t') for l in open(sys.argv[1]) if l.strip() and not l.startswith('#')]
bw = {r[1]: float(r[2]) for r in rows if r[0] == 'stream'}
bytes_per = {('D3Q19','f64'): 19*8, ('D3Q19','f32'): 19*4, ('D2Q9','f64'): 9*8, ('D2Q9','f32'): 9*4}
print('| lattice | size | precision | collision | threads | granflow MLUPS | lbmpy MLUPS | plain C MLUPS | granflow / lbmpy | granflow / C | roofline (copy+WA / 3QS) | granflow % of roofline | granflow % of in-place bound (copy+WA / 2QS) |')
print('|---|---|---|---|---|---|---|---|---|---|---|---|---|')
for r in rows:
    if r[0] == 'stream': continue
    lat, n, p, c, t, g, l, cr = r
    roof = float(bw[t]) * 1e9 / (3 * bytes_per[(lat, p)]) / 1e6
    def f(x): 
        try: return float(x)
        except: return None
    G, L, C = f(g), f(l), f(cr)
    ratio = lambda a, b: f'{a / b:.2f}' if a and b else '-'
    print(f'| {lat} | {n} | {p} | {c} | {t} | {g} | {l} | {cr} | {ratio(G, L)} | {ratio(G, C)} | {roof:.1f} | {100 * G / roof:.0f}% | {100 * G / (1.5 * roof):.0f}% |' if G else f'| {lat} | {n} | {p} | {c} | {t} | {g} | {l} | {cr} | - | - | {roof:.1f} | - | - |')
PY
