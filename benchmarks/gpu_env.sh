# Sourced by the GPU-machine scripts (gpu_session.sh, gpu_checks.sh, gpu_bg.sh), from the repo root: XLA's
# command-buffer flags (CUDA graphs, loops and conditionals included) as $CB, the carried cp312 wheels of
# benchmarks/fetch_gpu_wheels.sh installed into /tmp/site by `install_wheels DIR...`, and the paths.
CB="--xla_gpu_enable_command_buffer=FUSION,CUBLAS,CUBLASLT,CUSTOM_CALL,CUDNN,CONDITIONAL,WHILE --xla_gpu_graph_min_graph_size=1"
install_wheels() {
  local w
  for w in "$@"; do
    python3 -m pip install -q --no-index --no-deps --no-compile --no-cache-dir --upgrade --target /tmp/site "$w"/*.whl ||
      return 1
  done
}
export PYTHONPATH=/tmp/site:$PWD PYTHONUNBUFFERED=1
# `wait_job SECONDS WHAT`: waits until the caller's `running` is false, SECONDS pass or the file $UNTIL (if
# set) exists, calling the caller's `collect` every minute too (a call cut off by the lease still brings
# back what was done), then says which
wait_job() {
  local limit=$1 what=$2 t0=$SECONDS
  while running && [ $(( SECONDS - t0 )) -lt "$limit" ] && { [ -z "${UNTIL:-}" ] || [ ! -e "$UNTIL" ]; }; do
    sleep 5
    [ $(( (SECONDS - t0) % 60 )) -lt 5 ] && collect
  done
  running && echo "still running after $(( SECONDS - t0 ))s" || echo "$what finished after $(( SECONDS - t0 ))s"
}
