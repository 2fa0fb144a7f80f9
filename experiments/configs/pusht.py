"""Push-T scripted-expert demonstrations.

    python -m experiments collect_demos --config experiments/configs/pusht.py:default

Variants: `smoke` (4 episodes, seconds), `default` (200 episodes, seeds 0..199, about 2 minutes on 2 cores),
`large` (1000 episodes). Writes `<run_dir>/demos.zarr` (DP's zarr layout) and `<run_dir>/summary.json`.
"""

import ml_collections

EPISODES = {"smoke": 4, "default": 200, "large": 1000}


def get_config(arg: str = "default") -> ml_collections.ConfigDict:
    if arg not in EPISODES:
        raise ValueError(f"unknown variant {arg!r}; valid: {sorted(EPISODES)}")
    c = ml_collections.ConfigDict()
    c.task = "pusht"
    c.run_dir = f"runs/pusht_demos_{arg}"
    c.demos = ml_collections.ConfigDict()
    c.demos.num_episodes = EPISODES[arg]
    c.demos.seed_start = 0  # training seeds; the test seeds start at 100000
    c.demos.workers = 2
    c.demos.legacy = True
    c.demos.style = -1  # -1: the expert draws a style per seed; >= 0 forces one
    # std (px) of Gaussian noise on the executed target while the expert's command is recorded: demos then
    # cover states beside the expert's path, labelled with its corrections
    c.demos.action_noise = 0.0
    return c
