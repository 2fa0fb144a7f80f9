"""Installs s2l_jax: Short-to-Long Distillation of diffusion policies in JAX/Flax."""

from setuptools import find_packages, setup

# mujoco, mujoco-mjx and robosuite are pinned together: robosuite 1.5.x breaks on mujoco >= 3.10, the two
# mujoco packages must share a version, and robosuite 1.5.2 pins a mink that needs numpy < 2 (jax needs 2).
CORE = [
    "jax>=0.10.2,<0.13",
    "flax>=0.12.8,<0.13",
    "optax>=0.2.8,<0.3",
    "orbax-checkpoint>=0.12.4,<0.13",
    "ml-collections>=1.0,<2",
    "numpy>=2.0,<3",
    "pymunk>=6.6,<7",  # pymunk 7 departs from DP's Push-T physics at the first contact
    "shapely>=2.0,<3",
    "zarr>=3.1.3,<4",  # the replay writer relies on its atomic chunk writes
    "h5py>=3.10,<4",
    "tqdm>=4.66",
    "absl-py>=1.4",
    "matplotlib>=3.8,<4",
    "pillow>=10",
    "mujoco==3.9.0",
    "mujoco-mjx==3.9.0",
    "robosuite==1.5.1",
]

EXTRAS = {
    # torch is the CPU build that `torch==2.13.0` installs from this project's machines; the DP-import
    # equivalence tests need it (they skip without it)
    # tensorboardX (a 0.1 MB wheel) lets the TensorBoard writer's test run; W&B's test skips without wandb
    "test": [
        "pytest>=8",
        "pytest-xdist>=3.5",
        "ruff>=0.6",
        "torch==2.13.0",
        "dill>=0.3.8",
        "omegaconf>=2.3",
        "tensorboardX>=2.6",
    ],
    "import": ["torch==2.13.0", "dill>=0.3.8", "omegaconf>=2.3"],
    # metric writers beside metrics.jsonl (train.writers): TensorBoard event files and W&B (offline unless
    # WANDB_MODE / WANDB_API_KEY say otherwise)
    "loggers": ["tensorboardX>=2.6", "wandb>=0.17"],
    # jax with its CUDA 12 plugin and libraries, for NVIDIA GPUs (`pip install --dry-run` resolves it on 3.11)
    "gpu": ["jax[cuda12]>=0.10.2,<0.13"],
}

setup(
    name="s2l_jax",
    version="0.1.0",
    description="Short-to-Long Distillation of diffusion policies in JAX/Flax",
    packages=find_packages(include=["s2l_jax", "s2l_jax.*", "experiments", "experiments.*"]),
    python_requires=">=3.11",
    install_requires=CORE,
    extras_require=EXTRAS,
)
