#!/bin/bash
# Instruction counts (callgrind Ir, independent of the machine's load) of fig2_upper with the geometric
# camera at 0.5 s and 2.5 s simulated; their difference is the cost of 2 s of closed loop without
# the start-up. usage: OUT=/tmp/cg PYTHON=/work/main/.venv/bin/python tools/callgrind_loop.sh LABEL PYTHONPATH
# then: python tools/callgrind_split.py LABEL ...
cd "$(dirname "$0")/.." || exit 1
OUT=${OUT:-/tmp}
for d in 0.5 2.5; do
  PYTHONPATH=$2 valgrind --tool=callgrind --callgrind-out-file="$OUT/cg.$1.$d.out" \
    "${PYTHON:-python}" tools/run_fig2_upper.py $d > "$OUT/cg.$1.$d.log" 2>&1
  grep -h "Collected" "$OUT/cg.$1.$d.log"
done
