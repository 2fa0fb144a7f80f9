"""Short-to-Long Distillation on RoboMimic Square (NutAssemblySquare); built like lift_s2l.py (same stages, variants and
stochastic env; the `cpu` teacher trains 6000 steps).

    python -m experiments pipeline --config experiments/configs/square_s2l.py:cpu --out runs/square_s2l_cpu
"""

import ml_collections

from experiments.configs.lift_s2l import robomimic_s2l_config


def get_config(arg: str = "cpu") -> ml_collections.ConfigDict:
    return robomimic_s2l_config("square", arg)
