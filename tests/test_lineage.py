"""Records of what a cached stage was made from (distill.lineage), and the demo store's refusal to mix."""

import json

import ml_collections
import pytest

from experiments.configs import pusht
from s2l_jax.pipeline.demos import collect_expert_demos
from s2l_jax.pipeline.lineage import (
    INPUTS_FILE,
    check_inputs,
    config_changes,
    holds_no_work,
    read_inputs,
    without,
)


def test_without_removes_dotted_fields_and_leaves_the_original():
    d = {"a": {"b": 1, "c": {"d": 2, "e": 3}}, "f": 4}
    assert without(d, ("a.c.d", "f", "a.missing", "x.y")) == {"a": {"b": 1, "c": {"e": 3}}}
    assert d["a"]["c"]["d"] == 2 and d["f"] == 4


def test_check_inputs_records_accepts_growth_and_refuses_other_settings(tmp_path):
    stage = tmp_path / "rollouts"
    inputs = {"collect": {"num_episodes": 10, "mode_coef": 0.5, "seed": 0}, "task": "pusht"}
    assert read_inputs(stage) == {}
    check_inputs(stage, inputs, "teacher rollouts", grow=("collect.num_episodes",))
    assert read_inputs(stage) == inputs
    chunk = stage / "rollouts.zarr" / "data" / "action" / "0.0"  # a stored episode's chunk: work to keep
    chunk.parent.mkdir(parents=True)
    chunk.write_bytes(b"\0" * 8)
    grown = json.loads(json.dumps(inputs))
    grown["collect"]["num_episodes"] = 20
    check_inputs(stage, grown, "teacher rollouts", grow=("collect.num_episodes",))
    assert read_inputs(stage)["collect"]["num_episodes"] == 20  # the record follows the store
    other = json.loads(json.dumps(grown))
    other["collect"]["mode_coef"], other["task"] = 1.0, "lift"
    with pytest.raises(ValueError, match=r"made from other inputs \(collect\.mode_coef, task differ\)"):
        check_inputs(stage, other, "teacher rollouts", grow=("collect.num_episodes",))
    assert read_inputs(stage) == grown  # a refused check leaves the record as it was
    check_inputs(stage, inputs, "teacher rollouts", grow=("collect.num_episodes",))
    assert read_inputs(stage) == grown  # asked for fewer episodes, the store keeps (and records) its 20
    with pytest.raises(ValueError, match=r"collect\.num_episodes differ"):  # a policy's data may not grow
        check_inputs(stage, inputs, "a policy trained on data")
    (stage / INPUTS_FILE).write_text("{not json")
    with pytest.raises(ValueError, match=r"corrupt .*inputs\.json"):
        check_inputs(stage, inputs, "teacher rollouts")


def test_a_stage_that_failed_before_any_work_gives_way_to_other_settings(tmp_path):
    stage = tmp_path / "rollouts"
    typo = {"collect": {"method": "nope"}, "task": "pusht"}
    check_inputs(stage, typo, "teacher rollouts")
    # what a failed first attempt leaves: its record and the metadata of an empty store
    for meta in ("rollouts.zarr/.zgroup", "rollouts.zarr/meta/episode_ends/.zarray"):
        (stage / meta).parent.mkdir(parents=True, exist_ok=True)
        (stage / meta).write_text("{}")
    assert holds_no_work(stage)
    fixed = {"collect": {"method": "ddim"}, "task": "pusht"}
    check_inputs(stage, fixed, "teacher rollouts")  # no refusal: there was nothing to keep
    assert read_inputs(stage) == fixed and not (stage / "rollouts.zarr").exists()
    # once the stage holds anything (here the training's metrics), other settings are refused again
    (stage / "metrics.jsonl").write_text('{"step": 1}\n')
    assert not holds_no_work(stage)
    with pytest.raises(ValueError, match=r"collect\.method differ"):
        check_inputs(stage, typo, "teacher rollouts")
    assert (stage / "metrics.jsonl").exists() and read_inputs(stage) == fixed


def test_demo_store_refuses_a_collection_with_other_settings_before_any_episode(tmp_path):
    d = ml_collections.ConfigDict(pusht.get_config("default").demos.to_dict())
    d.num_episodes, d.workers = 1, 1
    assert collect_expert_demos(d, tmp_path)["num_episodes"] == 1
    recorded = read_inputs(tmp_path)
    assert recorded["task"] == "pusht" and "workers" not in recorded["demos"]
    d.workers = 2  # where the expert runs does not change the demos, and the stored seed is skipped
    assert collect_expert_demos(d, tmp_path)["num_episodes"] == 1
    d.style = 1
    with pytest.raises(
        ValueError, match=r"holds expert demos made from other inputs \(demos\.style differ\)"
    ):
        collect_expert_demos(d, tmp_path)
    with pytest.raises(ValueError, match="no scripted expert for task 'pusht2'"):
        collect_expert_demos(d, tmp_path / "typo", task="pusht2")
    assert not (tmp_path / "typo").exists()


def test_train_stage_refuses_a_policy_whose_extra_store_came_from_other_inputs(tmp_path):
    from experiments.configs import pusht_s2l
    from s2l_jax.pipeline.stages import _train_stage

    def record(folder, inputs):
        folder.mkdir(parents=True, exist_ok=True)
        (folder / INPUTS_FILE).write_text(json.dumps(inputs))

    cfg = pusht_s2l.get_config("smoke").student
    with cfg.unlocked():
        cfg.data.extra_paths = (str(tmp_path / "demos" / "demos.zarr"),)
    record(tmp_path / "rollouts", {"collect": {"seed": 0}})
    record(tmp_path / "student", {"data": {"collect": {"seed": 0}}, "extra_data": [{"demos": {"style": 0}}]})
    (tmp_path / "student" / "ckpt").mkdir()
    (tmp_path / "student" / "ckpt" / "policy.json").write_text("{}")  # the student it trained
    record(tmp_path / "demos", {"demos": {"style": 1}})  # the demos were made again, otherwise
    with pytest.raises(
        ValueError,
        match=r"a policy trained on data made from other inputs \(extra_data\[0\]\.demos\.style differ\)",
    ):
        _train_stage(cfg, tmp_path / "rollouts" / "rollouts.zarr", tmp_path / "student", print)


def test_config_changes_compares_lists_of_records_item_by_item_and_adopts_missing_fields():
    recorded = {"extra_data": [{}, {"demos": {"style": 0}}], "paths": [1, 2]}
    assert (
        config_changes(
            recorded, {"extra_data": [{"demos": {"style": 3}}, {"demos": {"style": 0}}], "paths": [1, 2]}
        )
        == []
    )
    assert config_changes(recorded, {"extra_data": [{}, {"demos": {"style": 1}}], "paths": [1, 2]}) == [
        "extra_data[1].demos.style"
    ]
    assert config_changes(recorded, {"extra_data": [{}], "paths": [2, 1]}) == ["extra_data", "paths"]


def test_checkpoint_lineage_tells_two_runs_of_one_config_apart(tmp_path):
    from s2l_jax.pipeline.stages import checkpoint_lineage

    for name, run_id in (("a", "1" * 32), ("b", "2" * 32), ("old", None)):
        ckpt = tmp_path / name / "ckpt"
        ckpt.mkdir(parents=True)
        recipe = {"config": {"train": {"lr": 1e-3}, "run_dir": name}}
        (ckpt / "policy.json").write_text(json.dumps({**recipe, "id": run_id} if run_id else recipe))
    a, b, old = (checkpoint_lineage(tmp_path / n / "ckpt") for n in ("a", "b", "old"))
    assert a["config"] == b["config"] == old["config"] == {"train": {"lr": 1e-3}}  # run_dir is free
    assert config_changes(a, b) == ["id"]
    assert config_changes(old, a) == []  # a record made before ids were kept adopts the checkpoint


def test_pipeline_refuses_up_front_to_retrain_a_teacher_beside_its_predecessors_rollouts(tmp_path):
    from experiments.configs import pusht_s2l
    from s2l_jax.pipeline.main_job import run_pipeline

    c = pusht_s2l.get_config("smoke")
    c.run_dir = str(tmp_path / "run")
    rollouts = tmp_path / "run" / "rollouts"
    rollouts.mkdir(parents=True)
    (rollouts / INPUTS_FILE).write_text(json.dumps({"task": "pusht", "teacher": {"id": "gone"}}))
    with pytest.raises(
        ValueError, match=r"run/rollouts holds the rollouts of a teacher that .*run/teacher no"
    ):
        run_pipeline(c, log=lambda *_: None)
    assert sorted(p.name for p in (tmp_path / "run").iterdir()) == ["rollouts"]  # nothing was made first
