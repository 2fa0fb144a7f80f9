#!/usr/bin/env bash
# Does a longer-trained teacher shrink the CPU main job's teacher-student gap? The `pusht_s2l.py:cpu`
# pipeline, run on the GPU machine (minutes instead of half an hour) once per teacher step count in $STEPS,
# each teacher's student trained with seeds 0 (the pipeline's) and $SEEDS (a seed sweep), every policy
# scored on the 100 validation seeds (200000..) in the static env, so no test seed is looked at. Numbers
# differ from the 2-core CPU's (other float rounding, other episodes): read the trend across $STEPS, not
# the level. On the GPU machine, from the repo root, with the carried wheels of fetch_gpu_wheels.sh:
#   STEPS="4000 8000" bash benchmarks/gpu_teacher_steps.sh start
#   bash benchmarks/gpu_teacher_steps.sh wait SECONDS   # copies the log and a tgz of the results to $OUT
set -uo pipefail
R=${RUN:-runs/gpu_teacher_steps}
STEPS=${STEPS:-"4000 8000"}
SEEDS=${SEEDS:-"1,2"}
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT" "$R"
source "$(dirname "$0")/gpu_env.sh"
export TQDM_MININTERVAL=30

running() { [ -f "$R/pid" ] && kill -0 "$(cat "$R/pid")" 2>/dev/null; }

collect() {
  cp "$R/job.log" "$OUT/teacher_steps_job.log" 2>/dev/null
  local found
  found=$(cd "$R" && find . -name report.json -o -name "sweep_from200000.json" -o -name train_summary.json \
    -o -name summary.json -o -name "*.jsonl" | sort)
  [ -n "$found" ] && tar czf "$OUT/teacher_steps.tgz" -C "$R" $found
}

case "${1:-}" in
  start)
    running && { echo "already running: pid $(cat "$R/pid")"; exit 0; }
    install_wheels .whl || exit 1  # the job's packages; `wait` needs none, so its call carries none
    : > "$R/job.sh"
    for s in $STEPS; do
      common="--config experiments/configs/pusht_s2l.py:cpu --config.teacher.train.num_steps=$s \
--config.teacher.train.eval_every=$s --config.demos.workers=16 --config.eval.seed_start=200000 \
--config.eval.noise_levels='(0.0,)'"
      cat >> "$R/job.sh" <<EOF
echo "=== teacher steps $s: pipeline"; date
python3 -m experiments pipeline $common --out $R/t$s
echo "=== teacher steps $s: student seeds $SEEDS"; date
python3 -m experiments sweep ${common/pusht_s2l.py:cpu/pusht_sweep.py:seed,cpu} --out $R/t$s \
  --config.sweep.grid='($SEEDS,)'
EOF
    done
    echo 'echo "=== done"; date' >> "$R/job.sh"
    setsid nohup bash "$R/job.sh" > "$R/job.log" 2>&1 < /dev/null &
    echo $! > "$R/pid"
    echo "started pid $(cat "$R/pid"), log $R/job.log"
    ;;
  wait)
    wait_job "${2:?wait SECONDS}" "teacher-steps job"
    collect
    grep -v -E "it/s\]|step/s|ep/s|s/it\]" "$R/job.log" | tail -40
    ;;
  *)
    echo "usage: $0 start | wait SECONDS" >&2
    exit 2
    ;;
esac
