"""Short-to-Long Distillation on RoboMimic Can (PickPlaceCan); built like lift_s2l.py.

    python -m experiments pipeline --config experiments/configs/can_s2l.py:cpu --out runs/can_s2l_cpu

Same stages, variants and stochastic env as lift_s2l.py. The stall rule's progress is −(eef-to-can distance
+ horizontal can-to-target distance in the goal bin), with a patience of 15 decisions. The `cpu` variant
is Lift's with twice the teacher steps (6000, validated every 2000): Can's expert episodes are three times
longer (156.6 steps). Measured on the 2-core machine beside other jobs (results/cpu_2core_can): success on
100 test seeds, teacher 0.22 static / 0.06 at gaussian 0.2, student 0.13 / 0.04 (commanded context);
mode-seeking collection succeeded in 38.7% of 150 episodes. The eval stage alone took 41 min.
`cpu_unet` (the CPU U-Nets, student predicting 16 actions; results/cpu_2core_can_unet): teacher 0.87 static
/ 0.23 at gaussian 0.2, collection 92% success; the student warm-started from the teacher 0.96 / 0.31
(commanded context; results/cpu_2core_can_warm), trained from scratch 0.90 / 0.26.
"""

import ml_collections

from experiments.configs.lift_s2l import robomimic_s2l_config


def get_config(arg: str = "cpu") -> ml_collections.ConfigDict:
    return robomimic_s2l_config("can", arg)
