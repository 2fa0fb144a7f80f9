"""The main job's cached stages, with training and collection replaced by fakes: a finished stage is
reused, an interrupted one resumed, and one made with other settings or from other inputs refused
(pipeline.stages). The evaluation stage's cache: tests/test_eval_stage_cache.py."""

import json
from pathlib import Path

import pytest

import s2l_jax.pipeline.stages as stages
from experiments.configs import pusht_s2l
from s2l_jax.pipeline.lineage import INPUTS_FILE, read_inputs


def _fake_training(monkeypatch, finish=True):
    """Replaces `train_and_evaluate` by one that writes the checkpoint recipe and summary a run leaves
    (finished unless `finish` is False: an interrupted run) and logs its (lr, validator)."""
    trained = []

    def train(cfg, workdir, stop_at=None, validate=None):
        ckpt = Path(workdir) / "ckpt"
        ckpt.mkdir(parents=True, exist_ok=True)
        recipe = {"id": f"{len(trained)}" * 32, "config": json.loads(cfg.to_json_best_effort())}
        (ckpt / "policy.json").write_text(json.dumps(recipe))
        summary = {"steps": cfg.train.num_steps, "finished": finish}
        (Path(workdir) / "train_summary.json").write_text(json.dumps(summary))
        trained.append((cfg.train.lr, validate))
        return summary

    monkeypatch.setattr(stages, "train_and_evaluate", train)
    return trained


def _rollouts(folder, inputs):
    """A store of teacher rollouts in `folder` recording `inputs`, holding one stored chunk (work to keep)."""
    chunk = folder / "rollouts.zarr" / "data" / "action" / "0.0"
    chunk.parent.mkdir(parents=True, exist_ok=True)
    chunk.write_bytes(b"\0" * 8)
    (folder / INPUTS_FILE).write_text(json.dumps(inputs))
    return folder / "rollouts.zarr"


def test_a_finished_training_stage_is_reused_and_one_with_other_settings_refused(tmp_path, monkeypatch):
    trained = _fake_training(monkeypatch)
    store = _rollouts(tmp_path / "rollouts", {"collect": {"rule": {"mode_coef": 0.5}}})
    cfg = pusht_s2l.get_config("smoke").student
    logged = []
    first = stages._train_stage(cfg, store, tmp_path / "student", logged.append)
    assert first == {"steps": 40, "finished": True} and len(trained) == 1
    assert callable(trained[0][1])  # validated: the smoke student has 2 validation episodes
    assert read_inputs(tmp_path / "student")["data"] == {"collect": {"rule": {"mode_coef": 0.5}}}
    # the same settings: cached, without training
    assert stages._train_stage(cfg, store, tmp_path / "student", logged.append) == first
    assert len(trained) == 1 and logged[-1] == "student: cached (40 steps)"
    # nor do evaluation settings or the steps fused per call make it another run (RERUN_FREE)
    cfg.eval.rule.num_candidates, cfg.train.steps_per_call = 4, 20
    stages._train_stage(cfg, store, tmp_path / "student", logged.append)
    assert len(trained) == 1
    # other training settings are refused, naming them, before any training
    lr, cfg.train.lr = cfg.train.lr, 3 * cfg.train.lr
    with pytest.raises(
        ValueError, match=r"student holds a run trained with other settings \(train\.lr differ\)"
    ):
        stages._train_stage(cfg, store, tmp_path / "student", logged.append)
    cfg.train.lr = lr
    # ... and so is a stage whose data now records other inputs (rollouts collected again, otherwise)
    (store.parent / INPUTS_FILE).write_text(json.dumps({"collect": {"rule": {"mode_coef": 1.0}}}))
    with pytest.raises(
        ValueError,
        match=r"student holds a policy trained on data made from other inputs \(data\.collect\.rule\.mode_coef differ\)",
    ):
        stages._train_stage(cfg, store, tmp_path / "student", logged.append)
    assert len(trained) == 1


def test_an_interrupted_training_stage_is_resumed(tmp_path, monkeypatch):
    trained = _fake_training(monkeypatch, finish=False)
    store = _rollouts(tmp_path / "rollouts", {})
    cfg = pusht_s2l.get_config("smoke").teacher
    cfg.eval.val_episodes = 0  # no validation: no validator
    stages._train_stage(cfg, store, tmp_path / "teacher", print)
    stages._train_stage(cfg, store, tmp_path / "teacher", print)
    assert trained == [(cfg.train.lr, None)] * 2  # a summary that is not finished: trained on


def _collect_config(tmp_path):
    c = pusht_s2l.get_config("smoke")
    c.run_dir = str(tmp_path / "run")
    ckpt = tmp_path / "run" / "teacher" / "ckpt"
    ckpt.mkdir(parents=True)
    (ckpt / "policy.json").write_text(json.dumps({"id": "t" * 32, "config": {"train": {"lr": 1e-3}}}))
    return c


def _fake_collection(monkeypatch):
    collected = []

    def collect(policy, params, cfg, task, out, workers=None):
        collected.append(cfg.num_episodes)
        _rollouts(Path(out), read_inputs(out))  # the collector's episodes: work to keep
        return {"num_episodes": cfg.num_episodes}

    monkeypatch.setattr(stages, "load_policy", lambda ckpt: (None, None, None))
    monkeypatch.setattr(stages, "missing_seeds", lambda cfg, out: [cfg.seed_start])  # a fake store's
    monkeypatch.setattr(stages, "collect_teacher_rollouts", collect)
    return collected


def test_teacher_rollouts_grow_by_more_episodes_and_refuse_other_settings(tmp_path, monkeypatch):
    collected = _fake_collection(monkeypatch)
    c = _collect_config(tmp_path)
    out = tmp_path / "run" / "rollouts"
    stages.collect_stage(c, c.collect, out)
    recorded = read_inputs(out)
    assert recorded == stages.collection_inputs(c, c.collect)
    assert recorded["teacher"]["id"] == "t" * 32 and "num_envs" not in recorded["collect"]
    c.collect.num_envs = 2  # where the episodes ran does not change them
    stages.collect_stage(c, c.collect, out)
    c.collect.num_episodes = 8  # more episodes of the same collection: the store grows
    stages.collect_stage(c, c.collect, out)
    assert collected == [4, 4, 8] and read_inputs(out)["collect"]["num_episodes"] == 8
    # other collection settings are refused before the teacher is loaded, naming them
    c.collect.rule.mode_coef = 1.0
    with pytest.raises(
        ValueError,
        match=r"run/rollouts holds teacher rollouts made from other inputs \(collect\.rule\.mode_coef differ\)",
    ):
        stages.collect_stage(c, c.collect, out)
    c.collect.rule.mode_coef = 0.5
    steps, c.collect.sampler.num_steps = c.collect.sampler.num_steps, 7
    with pytest.raises(ValueError, match=r"\(collect\.sampler\.num_steps differ\)"):
        stages.collect_stage(c, c.collect, out)
    c.collect.sampler.num_steps = steps
    # ... and so is another teacher: a retrained one has another run id
    (tmp_path / "run" / "teacher" / "ckpt" / "policy.json").write_text(
        json.dumps({"id": "u" * 32, "config": {"train": {"lr": 1e-3}}})
    )
    with pytest.raises(ValueError, match=r"\(teacher\.id differ\)"):
        stages.collect_stage(c, c.collect, out)
    assert collected == [4, 4, 8]


def test_the_validator_decides_by_the_eval_rule_and_is_none_without_episodes():
    cfg = pusht_s2l.get_config("smoke").student
    assert callable(stages.make_validator(cfg))
    cfg.eval.val_episodes = 0
    assert stages.make_validator(cfg) is None
    cfg = pusht_s2l.get_config("smoke").student
    cfg.eval.rule.pick = "farthest"  # a rule that cannot decide is refused when the validator is made
    with pytest.raises(ValueError, match="needs num_candidates > 1"):
        stages.make_validator(cfg)
