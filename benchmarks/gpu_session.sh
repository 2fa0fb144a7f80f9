#!/usr/bin/env bash
# One device call: denoiser benchmarks (optional), then (or resuming) the S2L pipeline on the GPU.
# Results land in $OUT. Usage (on the GPU machine, from the repo root, with cp312 wheels in .whl/, from benchmarks/fetch_gpu_wheels.sh):
#   BENCH=1 MJX=1 FID=1 PIPE=1 BUDGET_S=580 bash benchmarks/gpu_session.sh [extra --config.* overrides]
# GPUTEST (default 1): pytest -m gpu (tests/test_gpu.py); BENCH: denoiser + latency benchmarks; MJX: MJX env benchmark (needs .whl_mjx/); PHYS: MJX bare-env
# speed of coarser physics (PHYS_VARIANTS) beside the default model; FID: MJX closed-loop fidelity of the
# pipeline's teacher (once trained; FID_PHYSICS picks the twin's physics); SEARCH: the CPU-teacher search
# (benchmarks/teacher_search.py) in parallel processes while the pipeline runs in the background;
# SWEEPS: student sweeps on a carried run folder's rollouts (see below); PROF: the U-Net train-step and
# batch-1 sampling breakdown with a kernel-time profile (benchmarks/profile_unet.py), default XLA flags,
# then without Triton GEMMs and with command buffers (PROF_XLA=0: the first only; PROF_MAIN=0: not the first); MJXFAST: MJX per-step
# latency (solver iterations, command buffers; MJXF_CB=0 skips the latter) and a DDIM-1 student evaluation; PIPE (default 1): the
# pipeline with the time left. UNETFAST: the U-Net's train step and batch-1 sample with command buffers,
# "shift" convs beside "matmul" ones (UNETF_VARIANTS: others, e.g. unet_bf16_film_mm, matmul resampling),
# and fused train steps.
# The pipeline caches every stage under runs/pusht_s2l_gpu, so a second call on the same (warm) machine
# resumes where the first was cut off.
set -uo pipefail
source "$(dirname "$0")/gpu_env.sh"  # $CB (XLA command buffers), install_wheels, PYTHONPATH
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
install_wheels .whl || exit 1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
if [ "${BENCH:-0}" = 1 ]; then
  # U-Net at DP size: plain vs FiLM-precomputed sampling, scan unroll, then CUDA-graph (command buffer) flags
  timeout 220 python3 benchmarks/bench_denoisers.py --variants unet_bf16,unet_bf16_film,unet_fp32_film \
    --unroll 1,5 --iters 20 --sample-iters 5 --out "$OUT/bench_denoisers.json" 2>&1 | grep -v "^  " | tail -12
  XLA_FLAGS="$CB" \
    timeout 110 python3 benchmarks/bench_denoisers.py --variants unet_bf16_film --unroll 1,25 --iters 20 --sample-iters 5 \
    --out "$OUT/bench_denoisers_cmdbuf.json" 2>&1 | grep -v "^  " | tail -6
  timeout 100 python3 benchmarks/bench_latency.py --out "$OUT/bench_latency.json" 2>&1 | tail -8
fi
if [ "${PROF:-0}" = 1 ]; then
  [ "${PROF_MAIN:-1}" = 1 ] && timeout ${PROF_S:-240} python3 benchmarks/profile_unet.py ${PROF_ONLY:+--only $PROF_ONLY} --out "$OUT/profile_unet.json" 2>&1 | tail -40
  [ "${PROF_XLA:-1}" = 1 ] && XLA_FLAGS="--xla_gpu_enable_triton_gemm=false" timeout 100 python3 benchmarks/profile_unet.py \
    --only step,scan,sample --out "$OUT/profile_unet_notriton.json" 2>&1 | tail -4
  [ "${PROF_XLA:-1}" = 1 ] && XLA_FLAGS="$CB" \
    timeout 100 python3 benchmarks/profile_unet.py --only step,scan,trace --out "$OUT/profile_unet_cmdbuf.json" 2>&1 | tail -8
fi
if [ "${UNETFAST:-0}" = 1 ]; then
  # the two H100 U-Net targets under command buffers: copies-free "shift" convs beside the default "matmul"
  # ones (train step, batch-1 sample with scan unroll 1 and 25), then train steps fused per call
  XLA_FLAGS="$CB" timeout ${UNETF_S1:-170} python3 benchmarks/bench_denoisers.py --variants ${UNETF_VARIANTS:-unet_bf16_film,unet_bf16_film_shift} \
    --unroll 1,25 --iters 20 --sample-iters 5 --out "$OUT/bench_denoisers_shift_cmdbuf.json" 2>&1 | grep -v "^  " | tail -8
  XLA_FLAGS="$CB" timeout ${UNETF_S2:-110} python3 benchmarks/profile_unet.py --only step,scan --scan ${UNETF_SCAN:-8} \
    --conv-impl ${UNETF_IMPL:-shift} --out "$OUT/profile_unet_scan_cmdbuf.json" 2>&1 | tail -6
fi
if [ -d .whl_mjx ]; then
  install_wheels .whl_mjx || exit 1
fi
if [ "${GPUTEST:-1}" = 1 ]; then
  # tests/test_gpu.py: the same U-Net forward pass and MJX steps on the GPU and on the CPU (seconds)
  timeout 150 python3 -m pytest -q -m gpu -p no:cacheprovider tests/test_gpu.py 2>&1 | tail -4 | tee "$OUT/test_gpu.txt"
fi
if [ "${MJX:-0}" = 1 ]; then
  # MJX twin: bare env throughput and pymunk-vs-MJX evaluation wall time (untrained students: timing only)
  timeout ${MJX_BENCH_S:-240} python3 benchmarks/bench_mjx_env.py --students ${MJX_STUDENTS:-smoke,gpu} \
    --out "$OUT/bench_mjx_env.json" 2>&1 | tail -16
fi
if [ "${PHYS:-0}" = 1 ]; then
  timeout ${PHYS_S:-100} python3 benchmarks/bench_mjx_env.py --batches ${PHYS_BATCHES:-4096} --skip-eval \
    --physics-variants "${PHYS_VARIANTS:-timestep=0.02;timestep=0.05}" \
    --out "$OUT/bench_mjx_physics.json" 2>&1 | grep -v "^\s" | tail -12
fi
if [ -n "${SWEEPS:-}" ]; then
  # student sweeps (static env only) on a carried run folder's teacher rollouts, all sweeps in parallel:
  # SWEEPS="context_noise:0.0,0.2,0.4 horizon:2,4" SWEEP_RUN=runs/pusht_s2l_cpu_v5 SWEEP_VARIANT=cpu
  export XLA_PYTHON_CLIENT_PREALLOCATE=false
  for s in $SWEEPS; do
    timeout ${SWEEP_S:-400} python3 -m experiments sweep \
      --config experiments/configs/pusht_sweep.py:${s%%:*},${SWEEP_VARIANT:-cpu} \
      --config.sweep.grid="(${s#*:},)" --config.eval.noise_levels='(0.0,)' --out "$SWEEP_RUN" \
      > "$OUT/sweep_${s%%:*}.log" 2>&1 &
  done
  wait
  for d in "$SWEEP_RUN"/sweep_*; do cp "$d/sweep.json" "$OUT/$(basename "$d").json" 2>/dev/null; done
  # per-value results too, in case a sweep was cut off before writing its sweep.json
  (cd "$SWEEP_RUN" && tar czf "$OUT/sweep_values.tgz" sweep_*/*/eval sweep_*/*/student/metrics.jsonl 2>/dev/null)
  cat "$SWEEP_RUN"/sweep_*/sweep.md 2>/dev/null
fi
if [ "${MJXFAST:-0}" = 1 ]; then
  # where the twin's per-step latency goes: solver iterations (the default 1 against the former 10) and
  # line-search iterations, then the same kept on the device by command buffers; the smoke student with DDIM-1
  V=${MJXF_VARIANTS:-iterations=10;ls_iterations=1;ls_iterations=2}
  timeout ${MJXF_S1:-120} python3 benchmarks/bench_mjx_env.py --batches ${MJXF_B:-4096,8192} --skip-eval \
    --physics-variants "$V" --out "$OUT/bench_mjx_iters.json" 2>&1 | grep -v "^\s\|warp" | tail -14
  [ "${MJXF_CB:-1}" = 1 ] && XLA_FLAGS="$CB" timeout ${MJXF_S2:-120} python3 benchmarks/bench_mjx_env.py --batches ${MJXF_B:-4096,8192} --skip-eval \
    --physics-variants "$V" --out "$OUT/bench_mjx_iters_cmdbuf.json" 2>&1 | grep -v "^\s\|warp" | tail -14
  timeout ${MJXF_S3:-120} python3 benchmarks/bench_mjx_env.py --batches 64 --students smoke --eval-samplers ddim:1 \
    --eval-physics "${MJXF_EVAL_PHYSICS:-}" --out "$OUT/bench_mjx_eval_fast.json" 2>&1 | grep -v "^\s\|warp" | tail -8
fi
T=runs/pusht_s2l_gpu/teacher/ckpt
if [ "${FID:-0}" = 1 ] && [ -f $T/policy.json ]; then
  # closed-loop fidelity of the trained teacher: the same 100 test seeds on pymunk and on the MJX twin
  timeout ${MJX_FID_S:-200} python3 benchmarks/mjx_fidelity.py --checkpoint $T --episodes 100 \
    --physics "${FID_PHYSICS:-}" --out "$OUT/mjx_fidelity${FID_TAG:-}.json" 2>&1 | tail -12
fi
bundle_out() {  # at most 8 files come back: everything but the rollouts in one bundle
  (cd "$OUT" && ls | grep -v -E '^(rollouts.tgz|bundle.tgz)$' | tar czf bundle.tgz --remove-files -T -) 2>/dev/null
  ls -la "$OUT"
}
left=$(( ${BUDGET_S:-580} - SECONDS )); echo "pipeline/search get ${left}s"
pipe_rc=0
pipe_run() {
  timeout "$left" python3 -m experiments pipeline --config experiments/configs/pusht_s2l.py:gpu \
    --out runs/pusht_s2l_gpu "$@" >> "$OUT/pipeline.log" 2>&1
}
if [ "${SEARCH:-0}" = 1 ]; then
  # the pipeline (if PIPE=1) in the background on 60% of the GPU memory, the CPU-teacher search beside it;
  # every variant resumes from its checkpoint when a later call on the same machine runs it again
  pipe_pid=""
  if [ "${PIPE:-1}" = 1 ]; then XLA_PYTHON_CLIENT_MEM_FRACTION=0.6 pipe_run "$@" & pipe_pid=$!; fi
  export XLA_PYTHON_CLIENT_PREALLOCATE=false TQDM_DISABLE=1
  slimit=$(( ${BUDGET_S:-580} - SECONDS - 25 ))
  search_set() {  # DEMO_SET WORKERS EXTRA_FLAGS VARIANT...: collect that demo set, then train its variants
    local d=$1 w=$2 flags=$3; shift 3
    local D=runs/search_demos/$d variant=default; [ "$d" = large ] && variant=large
    [ -f $D/summary.json ] || python3 -m experiments collect_demos --config experiments/configs/pusht.py:$variant \
      --config.demos.workers=$w $flags --config.run_dir=$D > /dev/null 2>&1
    for v in "$@"; do
      timeout $slimit python3 benchmarks/teacher_search.py train --variant $v --demos $D/demos.zarr \
        --workdir runs/teacher_search >> "$OUT/search.log" 2>&1 &
    done
    wait
  }
  search_set default 4 "" ${SEARCH_DEFAULT:-pipe_10k rel_pipe_10k base_60k rel_60k w256_60k rel_w256_60k rel_lr1e-3_20k} &
  p1=$!
  search_set style0 2 "--config.demos.style=0" ${SEARCH_STYLE0:-style0_20k rel_style0_20k} &
  p2=$!
  search_set large 7 "" ${SEARCH_LARGE:-large_60k rel_large_60k} &
  p3=$!
  wait $p1 $p2 $p3
  python3 benchmarks/teacher_search.py merge --workdir runs/teacher_search --out "$OUT/teacher_search.json"
  if [ -n "$pipe_pid" ]; then wait $pipe_pid; pipe_rc=$?; fi
elif [ "${PIPE:-1}" = 1 ]; then
  pipe_run "$@"; pipe_rc=$?
fi
[ "${PIPE:-1}" = 1 ] || { bundle_out; exit 0; }
echo "pipeline exit: $pipe_rc"
grep -v -E "it/s\]|step/s|ep/s|s/it\]" "$OUT/pipeline.log" | tail -25
R=runs/pusht_s2l_gpu
for f in report.json report.md report.png; do cp "$R/$f" "$OUT/" 2>/dev/null; done
cp $R/teacher/metrics.jsonl "$OUT/teacher_metrics.jsonl" 2>/dev/null
cp $R/student/metrics.jsonl "$OUT/student_metrics.jsonl" 2>/dev/null
cp $R/rollouts/summary.json "$OUT/rollouts_summary.json" 2>/dev/null
[ -d $R/eval ] && tar czf "$OUT/eval.tgz" -C $R eval
# the teacher's rollouts are small: bring them home so students can be iterated on without the teacher
[ -d $R/rollouts/rollouts.zarr ] && tar czf "$OUT/rollouts.tgz" -C $R/rollouts rollouts.zarr
ls $R $R/eval 2>/dev/null | head -30
bundle_out
