"""Trains the main job's student (pusht_s2l.py:cpu) with another predicted horizon, in a run folder that
already holds a run's demos, teacher and rollouts; it validates deciding among N draws.

    python results/cpu_2core_student_candidates/train_h.py HORIZON RUN_DIR N
"""

import sys
from pathlib import Path

from experiments.configs import pusht_s2l
from s2l_jax.distill.pipeline import _train_stage, link_student_inputs

horizon, run, draws = int(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
c = pusht_s2l.get_config("cpu")
c.run_dir = str(run)
c.student.policy.horizon = horizon
c.eval.student_candidates = draws
link_student_inputs(c.student, c)
_train_stage(c.student, run / "rollouts" / "rollouts.zarr", run / "student", print)
