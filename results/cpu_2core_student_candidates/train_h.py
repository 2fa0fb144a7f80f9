"""Trains the main job's student with another predicted horizon on runs/main_s27's rollouts + demos."""
import sys
from pathlib import Path
from experiments.configs import pusht_s2l
from s2l_jax.distill.pipeline import _train_stage, link_student_inputs
h, run, n = int(sys.argv[1]), Path(sys.argv[2]), int(sys.argv[3])
c = pusht_s2l.get_config("cpu")
c.run_dir = str(run)
c.student.policy.horizon = h
c.eval.student_candidates = n
link_student_inputs(c.student, c)
_train_stage(c.student, run / "rollouts" / "rollouts.zarr", run / "student", print)
