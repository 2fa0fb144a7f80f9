#!/usr/bin/env bash
# Downloads the cp312 manylinux wheels the GPU machine lacks (it has jax, flax, optax, orbax, h5py, ...):
# .whl/ for the pipeline and benchmarks, .whl_mjx/ for the MJX twin. Run from the repo root on a machine
# with pip access; both folders are git-ignored here via .git/info/exclude and travel as `carry`.
set -euo pipefail
cd "$(dirname "$0")/.."
for d in /.whl/ /.whl_mjx/; do grep -qxF "$d" .git/info/exclude 2>/dev/null || echo "$d" >> .git/info/exclude; done
P=""
for n in 1 2014 2_17 2_24 2_27 2_28 2_31 2_34 2_35; do
  case $n in 1 | 2014) P="$P --platform manylinux${n}_x86_64" ;; *) P="$P --platform manylinux_${n}_x86_64" ;; esac
done
get() { python3 -m pip download -q --no-deps --only-binary=:all: --python-version 3.12 --implementation cp $P -d "$@"; }
# versions as in setup.py; the rest are their dependencies missing there
get .whl "pymunk==6.11.1" "cffi==2.0.0" "pycparser==3.0" "ml-collections==1.1.0" "shapely==2.1.2" \
  "zarr==3.1.5" "donfig==0.8.1.post1" "google-crc32c==1.9.1" "numcodecs==0.17.1" \
  "pytest==9.0.3" "pluggy==1.6.0" "iniconfig==2.3.0" "packaging==26.2"
get .whl_mjx "mujoco==3.9.0" "mujoco-mjx==3.9.0" "glfw==2.11.1" "pyopengl==4.0.0" "trimesh==5.2.5"
du -sh .whl .whl_mjx
