"""Shared builder of the RoboMimic expert-demo configs (lift.py, can.py, square.py)."""

import ml_collections

EPISODES = {"smoke": 2, "default": 200, "large": 1000}


def demo_config(task: str, arg: str) -> ml_collections.ConfigDict:
    if arg not in EPISODES:
        raise ValueError(f"unknown variant {arg!r}; valid: {sorted(EPISODES)}")
    c = ml_collections.ConfigDict()
    c.task = task
    c.run_dir = f"runs/{task}_demos_{arg}"
    c.demos = ml_collections.ConfigDict()
    c.demos.num_episodes = EPISODES[arg]
    c.demos.seed_start = 0  # training seeds; the test seeds start at 100000
    c.demos.workers = 2
    c.demos.keep_failures = True  # failed episodes are stored with success=False (filter on the metadata)
    return c
