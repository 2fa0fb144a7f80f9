"""RoboMimic Lift scripted-expert demonstrations.

    python -m experiments collect_demos --config experiments/configs/lift.py:default

Variants: `smoke` (2 episodes), `default` (200 episodes, seeds 0..199; 200/200 successes, mean 52.5 steps,
209 s with 2 workers on the shared 2-core machine), `large` (1000). Writes `<run_dir>/demos.zarr` (data/obs,
data/action = 7-D delta, data/abs_action = 10-D absolute) and `<run_dir>/summary.json`. Measured numbers:
benchmarks/bench_robomimic_expert.py.
"""

import ml_collections

from experiments.configs.robomimic_demos import demo_config


def get_config(arg: str = "default") -> ml_collections.ConfigDict:
    return demo_config("lift", arg)
