#!/usr/bin/env bash
# The :gpu pipeline (or, with CMD=figure, a figure) as a background job that outlives one device call (a
# call runs at most 10 minutes; the pipeline takes ~15-20). On the GPU machine, from the repo root, after
# benchmarks/gpu_checks.sh (or gpu_env.sh's install_wheels) installed the carried wheels into /tmp/site:
#   bash benchmarks/gpu_bg.sh start [extra --config.* overrides]   # starts it in its own session, returns
#   bash benchmarks/gpu_bg.sh wait SECONDS                         # until it ends, SECONDS pass or $UNTIL exists
#   bash benchmarks/gpu_bg.sh stop                                 # ends it (its finished stages stay)
# Each `wait` copies what exists so far into $OUT: the log, report and metrics, and the whole run folder
# but its weights (checkpoints' best/ and latest/; a DP-size one cannot come back) as run.tgz.part-*
# (15 MiB each; at home: cat run.tgz.part-* | tar xzf - -C RUN). Carried back to the GPU machine, such a
# folder resumes: its finished stages are reused without their weights. Stages are cached in the run folder.
set -uo pipefail
CMD=${CMD:-pipeline}
CONFIG=${CONFIG:-experiments/configs/pusht_s2l.py:gpu}
R=${RUN:-runs/pusht_s2l_gpu}
LOG=$R.log
PID=$R.pid
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT" "$(dirname "$R")"
source "$(dirname "$0")/gpu_env.sh"  # PYTHONPATH to the installed wheels
export TQDM_MININTERVAL=30

running() { [ -f "$PID" ] && kill -0 "$(cat "$PID")" 2>/dev/null; }

collect() {  # quietly unless asked to print the log's last lines and the files
  cp "$LOG" "$OUT/pipeline.log"
  for f in report.json report.md report.png; do cp "$R/$f" "$OUT/" 2>/dev/null; done
  local extra=()
  for f in teacher/metrics.jsonl student/metrics.jsonl rollouts/summary.json teacher/train_summary.json \
    student/train_summary.json eval; do
    [ -e "$R/$f" ] && extra+=("$f")
  done
  [ ${#extra[@]} -gt 0 ] && tar czf "$OUT/pipeline.tgz" -C "$R" "${extra[@]}"
  rm -f "$OUT"/run.tgz.part-*
  # a snapshot taken while the job writes is partial anyway (the last one, after it, is whole): no warnings
  tar --warning=no-file-changed --exclude='*/ckpt/best' --exclude='*/ckpt/latest' --exclude=LOCK -czf - -C "$R" . |
    split -b 15m - "$OUT/run.tgz.part-"
  if [ "${1:-}" = print ]; then
    grep -v -E "it/s\]|step/s|ep/s|s/it\]" "$LOG" | tail -30
    ls -la "$OUT"
  fi
}

case "${1:-}" in
  start)
    shift
    running && { echo "already running: pid $(cat "$PID")"; exit 0; }
    setsid nohup python3 -m experiments "$CMD" --config "$CONFIG" --out "$R" "$@" \
      > "$LOG" 2>&1 < /dev/null &
    echo $! > "$PID"
    echo "started pid $(cat "$PID"), log $LOG"
    ;;
  wait)
    wait_job "${2:?wait SECONDS}" "$CMD"
    collect print
    ;;
  stop)
    running && kill -- -"$(cat "$PID")" && echo "stopped pid $(cat "$PID")"
    collect print
    ;;
  *)
    echo "usage: $0 start [overrides] | wait SECONDS | stop" >&2
    exit 2
    ;;
esac
