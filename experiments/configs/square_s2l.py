"""Short-to-Long Distillation on RoboMimic Square (NutAssemblySquare); built like lift_s2l.py.

    python -m experiments pipeline --config experiments/configs/square_s2l.py:cpu --out runs/square_s2l_cpu

Same stages, variants and stochastic env as lift_s2l.py. The stall rule's progress is −(eef-to-handle
distance + horizontal nut-to-peg distance), with a patience of 15 decisions (the expert goes 53 steps
without a 5 mm gain while it turns the nut). The `cpu` variant is Lift's with twice the
teacher steps (6000, validated every 2000): Square's expert episodes are almost four times longer (196.2
steps). Measured on the 2-core machine beside other jobs (results/cpu_2core_square, 1:29 wall): teacher and
student 0.00 on the 100 test seeds, static and at gaussian 0.2; the CPU teacher does not learn Square.
"""

import ml_collections

from experiments.configs.lift_s2l import robomimic_s2l_config


def get_config(arg: str = "cpu") -> ml_collections.ConfigDict:
    return robomimic_s2l_config("square", arg)
