"""The main job under bad input and reuse, with the expert, training, collection and evaluation faked
(seconds): a refused re-run changes nothing, a second pipeline on a folder is refused, every config
problem is listed at once before any work, and a store asked for fewer episodes than it holds says so."""

import json
import os
import socket
from pathlib import Path

import numpy as np
import pytest

import s2l_jax.pipeline.demos as demos
import s2l_jax.pipeline.main_job as main_job
import s2l_jax.pipeline.stages as stages
from experiments.configs import pusht, pusht_s2l, pusht_teacher
from s2l_jax.io.lock import LOCK_FILE, LockHeld
from s2l_jax.pipeline.lineage import FewerThanStored
from s2l_jax.pipeline.validate import validate_pipeline_config, validate_train_config

QUIET = lambda *_: None


def _expert(args):
    seed, *_ = args
    t = 6 + seed % 3
    return {
        "action": np.full((t, 2), seed, np.float32),
        "state": np.zeros((t, 5), np.float32),
        "keypoint": np.zeros((t, 9, 2), np.float32),
        "n_contacts": np.zeros((t, 1), np.float32),
        "seed": seed,
        "success": True,
        "score": 1.0,
        "length": t,
    }


def _train(cfg, workdir, stop_at=None, validate=None, new_run=False):
    """What a finished training run leaves: recipe with an id, a saved state, a finished summary."""
    ckpt = Path(workdir) / "ckpt"
    (ckpt / "latest" / str(cfg.train.num_steps)).mkdir(parents=True, exist_ok=True)
    recipe = {"id": os.urandom(16).hex(), "config": json.loads(cfg.to_json_best_effort())}
    (ckpt / "policy.json").write_text(json.dumps(recipe))
    summary = {"steps": cfg.train.num_steps, "finished": True}
    (Path(workdir) / "train_summary.json").write_text(json.dumps(summary))
    return summary


def _collect(policy, params, cfg, task, out, workers=None):
    chunk = Path(out) / "rollouts.zarr" / "data" / "action" / f"{cfg.num_episodes}.0"
    chunk.parent.mkdir(parents=True, exist_ok=True)
    chunk.write_bytes(b"\0" * 8)  # the collector's episodes: work to keep
    return {"num_episodes": cfg.num_episodes, "mean_score": 0.5}


@pytest.fixture
def faked(monkeypatch):
    monkeypatch.setattr(demos, "_run", _expert)
    monkeypatch.setattr(stages, "train_and_evaluate", _train)
    monkeypatch.setattr(stages, "load_policy", lambda ckpt: (None, None, None))
    monkeypatch.setattr(stages, "missing_seeds", lambda cfg, out: [cfg.seed_start])  # a fake store's
    monkeypatch.setattr(stages, "collect_teacher_rollouts", _collect)
    monkeypatch.setattr(main_job, "_eval_stage", lambda *a, **k: [])
    monkeypatch.setattr(
        main_job, "write_report", lambda report, clock, run, *a: (run / "report.json").write_text("{}")
    )


def _config(run: Path):
    c = pusht_s2l.get_config("smoke")
    c.run_dir = str(run)
    return c


def _snapshot(folder: Path) -> dict[str, bytes]:
    return {str(p.relative_to(folder)): p.read_bytes() for p in sorted(folder.rglob("*")) if p.is_file()}


def test_a_refused_rerun_with_more_demos_or_rollouts_changes_nothing(faked, tmp_path):
    run = tmp_path / "run"
    main_job.run_pipeline(_config(run), log=QUIET)
    before = _snapshot(run)
    more_demos = _config(run)
    more_demos.demos.num_episodes = 8
    with pytest.raises(
        ValueError,
        match=r"teacher holds a policy trained on data made from other inputs \(data\.demos\.num_episodes",
    ):
        main_job.run_pipeline(more_demos, log=QUIET)
    assert _snapshot(run) == before  # the demo store did not grow, its record is as it was
    more_rollouts = _config(run)
    more_rollouts.collect.num_episodes = 8
    with pytest.raises(ValueError, match=r"student holds a policy .* \(data\.collect\.num_episodes differ\)"):
        main_job.run_pipeline(more_rollouts, log=QUIET)
    assert _snapshot(run) == before
    other_student = _config(run)
    other_student.student.train.lr *= 3
    with pytest.raises(
        ValueError, match=r"student holds a run trained with other settings \(train\.lr differ\)"
    ):
        main_job.run_pipeline(other_student, log=QUIET)
    assert _snapshot(run) == before
    main_job.run_pipeline(_config(run), log=QUIET)  # the run's own command still runs: nothing locked out


def test_rollouts_of_a_teacher_trained_afresh_refuse_up_front(faked, tmp_path):
    run = tmp_path / "run"
    main_job.run_pipeline(_config(run), log=QUIET)
    # the teacher's checkpoint is gone but the student made from its rollouts is not: a teacher trained now
    # gets a new id, and the student stage would refuse only after it (and the collection) ran
    for sub in ("teacher", "rollouts"):
        for p in sorted((run / sub).rglob("*"), reverse=True):
            p.unlink() if p.is_file() else p.rmdir()
    before = _snapshot(run)
    with pytest.raises(ValueError, match=r"student holds a policy trained on data made from a store, which"):
        main_job.run_pipeline(_config(run), log=QUIET)
    assert _snapshot(run) == before


def test_a_second_pipeline_on_a_folder_is_refused_before_any_write(faked, tmp_path):
    run = tmp_path / "run"
    run.mkdir()
    holder = {"pid": os.getppid(), "host": socket.gethostname(), "started": "2026-01-01T00:00:00+00:00"}
    (run / LOCK_FILE).write_text(json.dumps({**holder, "command": "pipeline"}))
    with pytest.raises(LockHeld, match=rf"run is in use by pipeline \(pid {holder['pid']} on "):
        main_job.run_pipeline(_config(run), log=QUIET)
    assert [p.name for p in run.iterdir()] == [LOCK_FILE]


def test_every_config_problem_is_listed_at_once_before_any_work(faked, tmp_path):
    run = tmp_path / "run"
    c = _config(run)
    c.collect.rule.mode_coef = 2.0  # |d| > 1
    c.demos.num_episodes = 0
    c.eval.num_episodes = -1
    c.student.policy.n_action_steps = 2  # its horizon is 1
    c.student.policy.context_noise = -0.2  # negative σ
    c.student.policy.context = 400  # the smoke collection's episodes end at 100 steps
    with pytest.raises(ValueError) as e:
        main_job.run_pipeline(c, log=QUIET)
    msg = str(e.value)
    assert (
        msg.startswith("6 problems in the config: (1) demos.num_episodes must be >= 1, got 0")
        and "\n" not in msg
    )
    for part in (
        "collect.rule / sampler: mode_coef d must lie in [-1, 1], got 2.0",
        "eval.num_episodes must be >= 1, got -1",
        "student.policy: action_offset 0 + n_action_steps 2 exceeds horizon 1",
        "student.policy.context_noise must be >= 0, got -0.2",
        "student.policy.context=400 is longer than any episode (at most 100 steps)",
    ):
        assert part in msg
    assert not run.exists()
    afile = tmp_path / "afile"
    afile.write_text("")
    c = _config(afile / "run")
    assert validate_pipeline_config(c) == [
        f"run_dir (--out) {afile / 'run'} lies under {afile}, which is a file"
    ]


def test_a_train_config_is_checked_against_its_data_and_folder(tmp_path):
    from conftest import write_circle_demos

    c = pusht_teacher.get_config("smoke")
    c.data.path = write_circle_demos(tmp_path / "demos.zarr")  # 30-step episodes
    assert validate_train_config(c, tmp_path / "out") == []
    c.policy.context, c.policy.context_noise, c.train.batch_size = 40, -1.0, 0
    c.eval.noise_levels = (0.0, "abc")
    (tmp_path / "afile").write_text("")
    assert validate_train_config(c, tmp_path / "afile") == [
        "train.batch_size must be >= 1, got 0",
        "policy.context_noise must be >= 0, got -1.0",
        "policy.context=40 is longer than any episode (at most 30 steps): no decision would see a full context",
        "eval.noise_kind / noise_level(s): noise level 'abc' is not a number",
        f"--out {tmp_path / 'afile'} is a file",
    ]


def test_eval_settings_and_folder_are_checked_before_the_first_episode(tmp_path, monkeypatch):
    import s2l_jax.pipeline.checkpoint_eval as checkpoint_eval

    config = pusht_teacher.get_config("smoke")
    monkeypatch.setattr(
        checkpoint_eval,
        "restore_policy",
        lambda ckpt, which: (None, None, config, {"which": which, "step": 1}),
    )
    ran = []
    monkeypatch.setattr(checkpoint_eval, "evaluate_policy", lambda *a, **k: ran.append(a))
    (tmp_path / "afile").write_text("")
    overrides = {"eval": {"rule": {"num_candidates": 4, "mode_coef": 2.0}, "num_episodes": 0}}
    with pytest.raises(ValueError) as e:
        checkpoint_eval.evaluate_checkpoint("ckpt", tmp_path / "afile" / "eval", overrides)
    assert str(e.value) == (
        "3 problems in the eval settings: (1) eval.num_episodes must be >= 1, got 0; (2) eval.rule / sampler: "
        f"mode_coef d must lie in [-1, 1], got 2.0; (3) --out {tmp_path / 'afile' / 'eval'} lies under "
        f"{tmp_path / 'afile'}, which is a file"
    )
    assert ran == []


def test_a_demo_store_asked_for_fewer_episodes_says_it_keeps_them_all(tmp_path, monkeypatch):
    monkeypatch.setattr(demos, "_run", _expert)
    d = pusht.get_config("smoke").demos
    d.workers = 1
    assert demos.collect_expert_demos(d, tmp_path)["num_episodes"] == 4
    d.num_episodes = 2
    with pytest.warns(
        FewerThanStored, match=r"already holds more expert demos than asked for \(demos\.num_episodes=4 > 2\)"
    ):
        assert demos.collect_expert_demos(d, tmp_path)["num_episodes"] == 4


def test_evaluation_metrics_go_to_the_checkpoints_writers(tmp_path, monkeypatch):
    pytest.importorskip("tensorboardX")
    from test_robustness_io import read_scalars

    import s2l_jax.pipeline.checkpoint_eval as checkpoint_eval

    config = pusht_teacher.get_config("smoke")
    config.train.writers = ("jsonl", "tensorboard")
    monkeypatch.setattr(checkpoint_eval, "with_policy_fields", lambda policy, *a, **k: policy)
    monkeypatch.setattr(
        checkpoint_eval.Sampler, "info", lambda self, policy: {"method": "ddpm", "num_steps": 10}
    )
    monkeypatch.setattr(checkpoint_eval, "plot_noise_curve", lambda *a, **k: None)

    def evaluate(policy, params, setup, noise, *a, **k):
        return {"noise": {"kind": noise.kind, "level": noise.level}, "mean_score": 0.5 + noise.level / 10,
                "mean_score_ci95": 0.1, "success_rate": 0.25, "n_episodes": 2}  # fmt: skip

    monkeypatch.setattr(checkpoint_eval, "evaluate_policy", evaluate)
    fake_policy = type("P", (), {"spec": type("S", (), {"n_action_steps": 8, "init_noise_scale": 1.0})()})()
    monkeypatch.setattr(
        checkpoint_eval,
        "restore_policy",
        lambda ckpt, which: (fake_policy, None, config, {"which": which, "step": 40}),
    )
    checkpoint_eval.evaluate_checkpoint("ckpt", tmp_path / "eval", {"eval": {"num_episodes": 2}})
    scalars = read_scalars(tmp_path / "eval" / "tensorboard")
    assert scalars["eval/none0/mean_score"] == [(40, 0.5)]
    assert scalars["eval/bid1/mean_score"] == [(40, pytest.approx(0.6))]
    assert scalars["eval/bid1/success_rate"] == [(40, 0.25)]
    assert not (tmp_path / "eval" / "metrics.jsonl").exists()  # eval.json holds the results
