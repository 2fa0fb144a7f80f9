#!/usr/bin/env bash
# The `:gpu` teacher alone (the issue's "teacher >= 0.90 with :gpu" check), as a background job that a
# device call's 10-minute limit does not kill: 500 scripted-expert demos -> pusht_teacher.py:gpu (DP's
# U-Net, 30k steps, best of its validations) -> the 100 test seeds, static env. On the GPU machine, from the
# repo root (installs the carried wheels of benchmarks/fetch_gpu_wheels.sh first):
#   bash benchmarks/gpu_teacher.sh start [extra --config.* overrides of the teacher]
#   bash benchmarks/gpu_teacher.sh wait SECONDS   # until it ends or SECONDS pass; copies log + results to $OUT
set -uo pipefail
R=${RUN:-runs/gpu_teacher}
DEMOS=${DEMOS:-500}
EPISODES=${EPISODES:-100}  # test seeds (fewer only for a check of this script)
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT" "$R"
source "$(dirname "$0")/gpu_env.sh"
export TQDM_MININTERVAL=30

running() { [ -f "$R/pid" ] && kill -0 "$(cat "$R/pid")" 2>/dev/null; }

collect() {
  cp "$R/job.log" "$OUT/teacher_job.log" 2>/dev/null
  for f in demos/summary.json teacher/metrics.jsonl teacher/train_summary.json; do
    [ -e "$R/$f" ] && cp "$R/$f" "$OUT/$(echo "$f" | tr / _)"
  done
  [ -d "$R/teacher/eval" ] && tar czf "$OUT/teacher_eval.tgz" -C "$R/teacher" eval
}

case "${1:-}" in
  start)
    shift
    running && { echo "already running: pid $(cat "$R/pid")"; exit 0; }
    overrides=""
    [ $# -gt 0 ] && overrides=$(printf ' %q' "$@")  # none: no empty '' argument
    cat > "$R/job.sh" <<EOF
set -e
python3 -m experiments collect_demos --config experiments/configs/pusht.py:default \
  --config.demos.num_episodes=$DEMOS --config.demos.workers=16 --out $R/demos
python3 -m experiments train --config experiments/configs/pusht_teacher.py:gpu \
  --config.data.path=$R/demos/demos.zarr --out $R/teacher $overrides
python3 -m experiments eval --checkpoint $R/teacher/ckpt --config experiments/configs/eval.py \
  --config.eval.noise_levels='(0.0,)' --config.eval.num_episodes=$EPISODES
EOF
    setsid nohup bash "$R/job.sh" > "$R/job.log" 2>&1 < /dev/null &
    echo $! > "$R/pid"
    echo "started pid $(cat "$R/pid"), log $R/job.log"
    ;;
  wait)
    wait_job "${2:?wait SECONDS}" "teacher job"
    collect
    grep -v -E "it/s\]|step/s|ep/s|s/it\]" "$R/job.log" | tail -25
    ;;
  *)
    echo "usage: $0 start [overrides] | wait SECONDS" >&2
    exit 2
    ;;
esac
