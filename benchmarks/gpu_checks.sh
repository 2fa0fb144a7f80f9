#!/usr/bin/env bash
# One device call's worth of the GPU acceptance checks, on the GPU machine from the repo root, with the cp312
# wheels of benchmarks/fetch_gpu_wheels.sh carried in .whl/ and .whl_mjx/; numbers land in $OUT:
#   bash benchmarks/gpu_checks.sh
# 1. DP's U-Net (bf16) under XLA command buffers: train step at batch 256 and 100-step sampling at batch 1
#    (scan unroll 1 and 25), 16 and 1600 (bench_denoisers_cmdbuf.json), and 8 train steps fused per call
#    (profile_unet_scan8_cmdbuf.json);
# 2. the MJX twin: bare-env steps/s at B = 1, 64, 1024, 4096 against pymunk on one and on all cores, and a
#    100-episode evaluation of the (untrained) smoke student with DDIM-1 on both backends (bench_mjx_env.json);
# 3. tests/test_gpu.py (GPU against CPU);
# 4. (unetflags, not in the default PARTS) the batch-1 sample under other XLA flag sets (UNET_FLAGS, |-separated);
# 5. (b1, not in the default PARTS) the batch-1 sample per U-Net layout and scan unroll in one process
#    (benchmarks/bench_unet_b1.py, B1_VARIANTS), under command buffers and then each of B1_FLAGS (|-separated);
# 6. (trainscan, not in the default PARTS) SCANS train steps fused per call (a list) per resampling impl
#    (SCAN_RESAMPLE, a list): profile_unet_scan{N}_{impl}_cmdbuf.json.
# PARTS picks and orders them (default "gputest unet unetscan mjx"); MJX_BATCHES: other bare-env batch sizes;
# MJX_ARGS: more bench_mjx_env.py arguments (e.g. '--physics-variants fast --eval-physics ;fast'); MJX_S: its timeout.
# Then benchmarks/gpu_bg.sh can start the :gpu pipeline in the background.
set -uo pipefail
OUT=${OUT:-/tmp/out}
mkdir -p "$OUT"
source "$(dirname "$0")/gpu_env.sh"  # $CB (XLA command buffers), install_wheels, PYTHONPATH
install_wheels .whl .whl_mjx || exit 1
nvidia-smi --query-gpu=name,memory.total --format=csv,noheader | tee "$OUT/gpu.txt"
unet() {
  XLA_FLAGS="$CB" timeout 120 python3 benchmarks/bench_denoisers.py --variants unet_bf16_film --unroll 1,25 --iters 20 \
    --sample-iters 5 --out "$OUT/bench_denoisers_cmdbuf.json" 2>&1 | grep -v "^  " | tail -6
}
unetscan() {
  XLA_FLAGS="$CB" timeout 90 python3 benchmarks/profile_unet.py --only step,scan --scan 8 \
    --out "$OUT/profile_unet_scan8_cmdbuf.json" 2>&1 | tail -5
}
mjx() {
  timeout ${MJX_S:-170} python3 benchmarks/bench_mjx_env.py ${MJX_BATCHES:+--batches $MJX_BATCHES} --students smoke --eval-samplers ddim:1 ${MJX_ARGS:-} --out "$OUT/bench_mjx_env.json" \
    2>&1 | grep -v "^\s\|warp" | tail -14
}
unetflags() {  # the batch-1 100-step sample (scan unroll 25) under command buffers plus each of UNET_FLAGS
  local f i=0
  IFS='|' read -ra sets <<< "${UNET_FLAGS:-|--xla_gpu_triton_gemm_any=true|--xla_gpu_enable_triton_gemm=false}"
  for f in "${sets[@]}"; do
    XLA_FLAGS="$CB $f" timeout ${UNETF_S:-60} python3 benchmarks/profile_unet.py --only sample --unroll 25 \
      --out "$OUT/profile_unet_b1_flags$i.json" 2>&1 | tail -1 | sed "s|^|[${f:-cmdbuf only}] |"
    i=$((i + 1))
  done
}
b1() {
  local f i=0
  IFS='|' read -ra sets <<< "${B1_FLAGS:-}"
  for f in "" "${sets[@]}"; do
    XLA_FLAGS="$CB $f" timeout ${B1_S:-150} python3 benchmarks/bench_unet_b1.py \
      --variants "${B1_VARIANTS:-matmul:xla@25,matmul:matmul@25,matmul:matmul@50}" \
      --out "$OUT/bench_unet_b1_flags$i.json" 2>&1 | grep "ms (\|Error" | sed "s|^|[${f:-cmdbuf only}] |"
    i=$((i + 1))
  done
}
trainscan() {
  local n impl
  for n in ${SCANS:-16}; do
    for impl in ${SCAN_RESAMPLE:-xla}; do
      XLA_FLAGS="$CB" timeout ${SCAN_S:-90} python3 benchmarks/profile_unet.py --only scan --scan "$n" \
        --resample-impl "$impl" --out "$OUT/profile_unet_scan${n}_${impl}_cmdbuf.json" 2>&1 | grep "ms  (\\|Error" |
        sed "s|^|[scan $n, resample $impl] |"
    done
  done
}
gputest() {
  timeout 150 python3 -m pytest -q -m gpu -p no:cacheprovider tests/test_gpu.py 2>&1 | tail -4 | tee "$OUT/test_gpu.txt"
}
for part in ${PARTS:-gputest unet unetscan mjx}; do $part; done
