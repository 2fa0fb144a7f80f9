"""The smoke pipeline (`pusht_s2l.py:smoke`) end to end, once per module, and what is made from its run
folder: a re-run, refused re-runs with other settings, a given teacher checkpoint, student and collection
sweeps. Minutes on 2 CPU cores, so slow; the stages' caches and the report are unit-tested, fast, in
tests/test_pipeline_stages.py, tests/test_pipeline_report.py and tests/test_eval_stage_cache.py."""

import json
import shutil
from pathlib import Path

import jax
import ml_collections
import numpy as np
import pytest

from experiments.configs import pusht_s2l, pusht_sweep
from s2l_jax.data.replay_store import load_replay
from s2l_jax.eval import metrics
from s2l_jax.pipeline.checkpoint_eval import eval_setup
from s2l_jax.pipeline.main_job import run_pipeline
from s2l_jax.pipeline.report import format_timing
from s2l_jax.pipeline.stages import _eval_stage, collect_stage
from s2l_jax.pipeline.sweep import run_student_sweep
from s2l_jax.train.checkpoint import load_policy, saved_step

pytestmark = pytest.mark.slow

QUIET = lambda *_: None
STAGES = {"demos", "teacher", "eval", "collect", "student"}


@pytest.fixture(scope="module")
def smoke(tmp_path_factory):
    """(config, report, report.json as first written) of the smoke pipeline run in a fresh folder."""
    c = pusht_s2l.get_config("smoke")
    c.run_dir = str(tmp_path_factory.mktemp("smoke") / "run")
    report = run_pipeline(c, log=QUIET)
    saved = json.loads((Path(c.run_dir) / "report.json").read_text())
    return c, report, saved


def test_the_smoke_run_evaluates_both_teachers_and_the_student(smoke):
    c, report, saved = smoke
    run = Path(c.run_dir)
    assert list(report["eval"]) == ["teacher", "teacher_closed", "student"]
    for name, ckpt in (("teacher", "teacher"), ("teacher_closed", "teacher"), ("student", "student")):
        assert sorted({r["noise"]["level"] for r in report["eval"][name]}) == [0.0, 1.0]
        # each result names the train state it evaluated (the report's row label uses its step)
        restored = saved_step(run / ckpt / "ckpt")
        assert restored["step"] > 0 and all(r["checkpoint"] == restored for r in report["eval"][name])
        assert all(r["seeds"] == [100_000, 100_001, 100_002] for r in report["eval"][name])
    # the closed-loop teacher executes one action of each chunk; its file records it
    closed = json.loads((run / "eval" / "teacher_closed_bid1_commanded.json").read_text())
    opened = json.loads((run / "eval" / "teacher_bid1_commanded.json").read_text())
    assert (opened["inputs"]["n_action_steps"], closed["inputs"]["n_action_steps"]) == (8, 1)
    assert [r["context_source"] for r in report["eval"]["student"]] == ["commanded", "commanded", "executed"]
    assert saved["rollouts"]["num_episodes"] == 4 and saved["deviations"] == []


def test_the_smoke_report_records_each_stages_time_and_the_machine(smoke):
    c, _, saved = smoke
    run = Path(c.run_dir)
    assert set(saved["seconds"]) == STAGES and set(saved["cpu_seconds"]) == STAGES
    assert saved["cpu_seconds"]["teacher"] > 0 and saved["seconds"]["teacher"] > 0
    assert saved["machine"]["backend"] == jax.default_backend() and saved["machine"]["cores"] >= 1
    assert format_timing(saved).startswith("stages: demos ")
    assert format_timing(saved) in (run / "report.md").read_text()
    assert (run / "report.png").exists()


def test_the_smoke_report_pairs_the_student_with_both_teacher_baselines(smoke):
    c, report, saved = smoke
    # student − teacher, paired on the same seeds: with every seed shared, the difference of the means
    paired = {(g["baseline"], g["noise"]["level"], g["context_source"]): g for g in saved["paired"]}
    assert len(paired) == len(saved["paired"]) == 6 and {g["policy"] for g in saved["paired"]} == {"student"}
    for base in ("teacher", "teacher_closed"):
        for r in report["eval"]["student"]:
            t = next(x for x in report["eval"][base] if x["noise"] == r["noise"])
            g = paired[(base, r["noise"]["level"], r["context_source"])]
            assert g["n"] == r["n_episodes"] and g["gap"] == pytest.approx(r["mean_score"] - t["mean_score"])
    md = (Path(c.run_dir) / "report.md").read_text()
    assert "| policy − baseline |" in md
    assert "| student − teacher | bid 1 | executed |" in md and "| student − teacher_closed | none 0 |" in md


def test_a_rerun_finds_every_stage_cached_and_keeps_the_stage_history(smoke):
    c, report, saved = smoke
    run = Path(c.run_dir)
    before = json.loads((run / "report.json").read_text())
    again = run_pipeline(c, log=QUIET)
    assert again["table"] == report["table"] and again["eval"] == report["eval"]
    # ... and keeps the earlier invocations' stage times next to its own (~0 s for the cached stages)
    resaved = json.loads((run / "report.json").read_text())
    assert resaved["invocations"][:-1] == before["invocations"]
    assert resaved["invocations"][0]["seconds"] == saved["seconds"]
    assert resaved["invocations"][-1]["seconds"] == resaved["seconds"]
    assert resaved["stage_seconds"]["teacher"] == pytest.approx(
        sum(r["seconds"]["teacher"] for r in resaved["invocations"])
    )
    assert resaved["seconds"]["teacher"] < saved["seconds"]["teacher"]


def test_a_run_folder_carried_without_its_weights_reports_as_before(smoke, tmp_path):
    """A run folder copied home without its checkpoints' weights (as benchmarks/gpu_bg.sh brings one back
    from the GPU machine) resumes with every finished stage reused; a stage that needs the weights says so."""
    c, report, _ = smoke
    carried = tmp_path / "carried"
    shutil.copytree(c.run_dir, carried, ignore=shutil.ignore_patterns("best", "latest", "LOCK"))
    assert (carried / "teacher" / "ckpt" / "policy.json").exists()
    assert not list(carried.glob("*/ckpt/latest")) and not list(carried.glob("*/ckpt/best"))
    c2 = ml_collections.ConfigDict(c.to_dict())
    c2.run_dir = str(carried)
    again = run_pipeline(c2, log=QUIET)
    assert again["eval"] == report["eval"] and again["table"] == report["table"]
    next(carried.glob("eval/student_*.json")).unlink()  # a result to make again: the weights are needed
    with pytest.raises(
        FileNotFoundError, match=r"student/ckpt holds no saved train state .* without its weights"
    ):
        run_pipeline(c2, log=QUIET)


def test_stages_made_with_other_settings_are_refused(smoke, tmp_path):
    c, _, _ = smoke
    run = Path(c.run_dir)
    # a student trained with other settings: refused, naming the fields
    changed = pusht_s2l.get_config("smoke")
    changed.run_dir, changed.student.train.lr = c.run_dir, 3 * c.student.train.lr
    with pytest.raises(
        ValueError, match=r"run/student holds a run trained with other settings \(train\.lr differ\)"
    ):
        run_pipeline(changed, log=QUIET)
    # nor teacher rollouts collected with other settings, nor a student trained on other rollouts
    changed = pusht_s2l.get_config("smoke")
    changed.run_dir, changed.collect.rule.mode_coef = c.run_dir, 1.0
    refused = (
        r"run/rollouts holds teacher rollouts made from other inputs \(collect\.rule\.mode_coef differ\)"
    )
    with pytest.raises(ValueError, match=refused):
        run_pipeline(changed, log=QUIET)
    shutil.copytree(run, tmp_path / "run3", ignore=shutil.ignore_patterns("rollouts"))
    changed.run_dir = str(tmp_path / "run3")
    refused = (
        r"run3/student holds a policy trained on data made from other inputs \(data\.collect\.rule\.mode_coef"
    )
    with pytest.raises(ValueError, match=refused):
        run_pipeline(changed, log=QUIET)
    assert not (tmp_path / "run3" / "rollouts").exists()  # refused before it collected anything


def test_a_given_teacher_checkpoint_replaces_teacher_training(smoke, tmp_path):
    c, report, _ = smoke
    c2 = pusht_s2l.get_config("smoke")
    c2.run_dir = str(tmp_path / "run2")
    c2.teacher.checkpoint = str(Path(c.run_dir) / "teacher" / "ckpt")  # as `import_dp` writes one
    other = run_pipeline(c2, log=QUIET)
    assert not (tmp_path / "run2" / "teacher").exists()
    for name in ("teacher", "teacher_closed"):
        assert [r["mean_score"] for r in other["eval"][name]] == [
            r["mean_score"] for r in report["eval"][name]
        ]


def test_a_student_sweep_reuses_the_runs_rollouts_and_pairs_each_seed_with_both_teachers(smoke):
    c, report, _ = smoke
    run = Path(c.run_dir)
    # one trained and evaluated student per value, deciding by the student's rule (student.eval.rule)
    sw = pusht_sweep.get_config("context_noise,smoke")
    sw.run_dir, sw.sweep.grid, sw.sweep.num_steps = c.run_dir, (0.0, 0.3), 20
    sw.student.eval.rule.num_candidates, sw.student.eval.rule.mode_coef = 3, -0.5
    sw.sweep.seeds = (0, 2)  # each value trains with both seeds, the student's own (0) in its folder
    out = run_student_sweep(sw, log=QUIET)
    assert list(out["runs"]) == ["0.0", "0.3"]
    saved = json.loads((run / "sweep_policy.context_noise" / "sweep.json").read_text())
    teacher_static, closed_static = report["eval"]["teacher"][0], report["eval"]["teacher_closed"][0]
    for r in saved["runs"].values():
        assert r["train"]["steps"] == 20
        assert [e["noise"]["level"] for e in r["eval"] if e["context_source"] == "commanded"] == [0.0, 1.0]
        assert [e["selection"] for e in r["eval"]] == [{"num_candidates": 3, "mode_coef": -0.5}] * 3
        assert list(r["seeds"]) == ["0", "2"] and r["eval"] == r["seeds"]["0"]["eval"]
        # each seed's student is paired with the run's teachers, open loop first; the seed mean averages
        # both seeds' gaps to each
        s0, s2 = (r["seeds"][k] for k in ("0", "2"))
        assert [g["baseline"] for g in s0["paired"]] == ["teacher"] * 3 + ["teacher_closed"] * 3
        static = lambda s, base: next(g for g in s["paired"] if g["baseline"] == base)
        assert static(s0, "teacher")["noise"]["level"] == 0.0
        assert static(s0, "teacher")["gap"] == pytest.approx(
            metrics.paired_gap(s0["eval"][0], teacher_static)[0]
        )
        assert static(s0, "teacher_closed")["gap"] == pytest.approx(
            metrics.paired_gap(s0["eval"][0], closed_static)[0]
        )
        mean = r["seed_mean"][0]
        assert mean["seed_scores"] == [s0["eval"][0]["mean_score"], s2["eval"][0]["mean_score"]]
        assert mean["mean_score"] == pytest.approx(np.mean(mean["seed_scores"]))
        for key, base in (("gap", "teacher"), ("gap_closed", "teacher_closed")):
            assert mean[key] == pytest.approx((static(s0, base)["gap"] + static(s2, base)["gap"]) / 2)
        # each seed's student is also paired with the run's own student, at every level it has
        # and context source (the executed context's evaluation with the run's executed one)
        own = s2["minus_run_student"]
        assert [(g["noise"]["level"], g["context_source"]) for g in own] == [
            (0.0, "commanded"), (1.0, "commanded"), (1.0, "executed")
        ] and {g["n"] for g in own} == {3}  # fmt: skip
        for g, e in zip(own, s2["eval"]):
            base = next(
                b for b in report["eval"]["student"]
                if (b["noise"], b["context_source"]) == (e["noise"], e["context_source"])
            )  # fmt: skip
            assert g["gap"] == pytest.approx(metrics.paired_gap(e, base)[0])
    # an evaluation from other seeds (eval.seed_start, e.g. the validation seeds) is its own file
    ev = ml_collections.ConfigDict(sw.eval.to_dict())
    ev.seed_start, ev.noise_levels = 200_000, (0.0,)
    val = _eval_stage("teacher", run / "teacher" / "ckpt", ev, eval_setup(sw, ev), run / "eval", print)
    assert val[0]["seeds"] == [200_000, 200_001, 200_002] and teacher_static["seeds"][0] != 200_000
    assert (run / "eval" / "teacher_bid0_commanded_from200000.json").exists()
    assert (
        json.loads((run / "eval" / "teacher_bid0_commanded.json").read_text())["seeds"]
        == teacher_static["seeds"]
    )
    seed2 = run / "sweep_policy.context_noise" / "0.3" / "seed2" / "student" / "ckpt"
    assert load_policy(seed2)[2].train.seed == 2
    assert "| 0.3 | mean of 2 | none 0 | commanded |" in (seed2.parents[3] / "sweep.md").read_text()
    # the same sweep on the validation seeds: the trained students are reused, evaluated on those seeds
    # into files of their own, and paired with the teacher's evaluation there (the closed-loop teacher
    # has none on those seeds)
    sw.eval.seed_start, sw.eval.noise_levels, sw.sweep.seeds = 200_000, (0.0,), ()
    val = run_student_sweep(sw, log=QUIET)["runs"]["0.3"]
    assert val["eval"][0]["seeds"] == [200_000, 200_001, 200_002]
    assert [(g["baseline"], g["n"]) for g in val["paired"]] == [("teacher", 3)]
    assert val["train"]["steps"] == 20 and "seeds" not in val
    swept = seed2.parents[3]
    assert json.loads((swept / "sweep_from200000.json").read_text())["seed_start"] == 200_000
    assert json.loads((swept / "sweep.json").read_text())["runs"]["0.3"]["seeds"]  # the test seeds' sweep
    ckpt = run / "sweep_policy.context_noise" / "0.3" / "student" / "ckpt"
    assert load_policy(ckpt)[0].spec.context_noise == 0.3
    assert (run / "sweep_policy.context_noise" / "sweep.png").exists()


def test_a_student_sweep_whose_base_config_collected_otherwise_is_refused_at_once(smoke):
    c, _, _ = smoke
    sw = pusht_sweep.get_config("seed,smoke")
    sw.run_dir, sw.collect.sampler.num_steps = c.run_dir, 7
    with pytest.raises(
        ValueError, match=r"collected with other settings .*\(collect\.sampler\.num_steps differ\)"
    ):
        run_student_sweep(sw, log=QUIET)
    assert not (Path(c.run_dir) / "sweep_train.seed").exists()


def test_a_collection_sweep_reuses_the_runs_rollouts_for_its_own_value(smoke):
    c, _, _ = smoke
    run = Path(c.run_dir)
    # Fig. 3b's d: the run's own d reuses its rollouts, another d collects its own
    sw = pusht_sweep.get_config("mode_coef,smoke")
    sw.run_dir, sw.sweep.grid, sw.sweep.num_steps = c.run_dir, (0.5, 1.0), 20
    out = run_student_sweep(sw, log=QUIET)
    swept = run / "sweep_collect.rule.mode_coef"
    assert not (swept / "0.5" / "rollouts").exists()
    assert out["runs"]["0.5"]["rollouts"] == json.loads((run / "rollouts" / "summary.json").read_text())
    assert out["runs"]["1.0"]["rollouts"]["num_episodes"] == 4
    for d, store in (("0.5", run / "rollouts"), ("1.0", swept / "1.0" / "rollouts")):
        assert load_policy(swept / d / "student" / "ckpt")[2].data.path == str(store / "rollouts.zarr")
    assert (swept / "sweep_values.png").exists() and "teacher rollouts" in (swept / "sweep.md").read_text()


def test_more_rollouts_start_from_a_copy_of_the_runs_and_equal_a_fresh_collection(smoke, tmp_path):
    c, _, _ = smoke
    run = Path(c.run_dir)
    sw = pusht_sweep.get_config("rollouts,smoke")
    sw.run_dir, sw.sweep.grid, sw.sweep.num_steps = c.run_dir, (8,), 20
    logged = []
    out = run_student_sweep(sw, log=logged.append)
    assert (
        f"sweep collect.num_episodes=8: starting from a copy of the rollouts in {run / 'rollouts'}" in logged
    )
    assert out["runs"]["8"]["rollouts"]["num_episodes"] == 8
    record = run / "sweep_collect.num_episodes" / "8" / "rollouts" / "collect.json"
    assert json.loads(record.read_text())["num_episodes"] == 8  # what a later, larger value may start from
    more = ml_collections.ConfigDict(sw.collect.to_dict())
    more.num_episodes = 8
    collect_stage(sw, more, tmp_path / "fresh")
    grown = load_replay(run / "sweep_collect.num_episodes" / "8" / "rollouts" / "rollouts.zarr")
    fresh = load_replay(tmp_path / "fresh" / "rollouts.zarr")
    assert grown.meta_values("seed") == fresh.meta_values("seed")
    np.testing.assert_array_equal(grown.data["obs"], fresh.data["obs"])
    run_store = load_replay(run / "rollouts" / "rollouts.zarr")
    np.testing.assert_array_equal(grown.data["obs"][: run_store.num_steps], run_store.data["obs"])
