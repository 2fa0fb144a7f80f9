"""docs/results.md is rebuilt from result JSON files, and only between its markers."""

import json

import pytest

from s2l_jax.distill.sweep import seed_means
from s2l_jax.eval.results_table import (
    END,
    START,
    nest_headings,
    pipeline_rows,
    sweep_table,
    update_results_doc,
)


def _report():
    result = {
        "noise": {"kind": "none", "level": 0.0},
        "context_source": "commanded",
        "mean_score": 0.5,
        "mean_score_ci95": 0.1,
        "success_rate": 0.25,
        "success_rate_ci95": [0.1, 0.4],
        "n_episodes": 4,
    }
    cfg = {"model": {"kind": "mlp"}, "train": {"num_steps": 10}, "policy": {"context": 0}}
    return {"config": {"teacher": cfg, "student": cfg}, "eval": {"teacher": [result], "student": [result]}}


def test_update_results_doc_replaces_only_the_marked_block(tmp_path):
    (tmp_path / "results" / "run_a").mkdir(parents=True)
    (tmp_path / "results" / "run_a" / "report.json").write_text(json.dumps(_report()))
    doc = tmp_path / "results.md"
    doc.write_text(f"intro\n{START}\nstale\n{END}\noutro\n")
    body = update_results_doc(doc, tmp_path / "results")
    text = doc.read_text()
    assert text.startswith("intro\n") and text.endswith("outro\n") and "stale" not in text
    assert (
        "| run_a (CPU) | teacher (mlp, 10 steps) | none 0 | - | 0.500 ± 0.100 | 0.25 [0.10, 0.40] | - | 4 |"
        in body
    )


def test_student_rows_give_their_paired_gap_to_the_teacher():
    report = _report()
    seeds = [10, 11, 12, 13]
    report["eval"]["teacher"] = [dict(report["eval"]["teacher"][0], seeds=seeds, scores=[1.0, 0.5, 0.5, 0.0])]
    # per seed: -0.5, 0, 0, +0.5 → mean 0, sd sqrt(1/6), half-width 1.96 · sqrt(1/6) / 2 = 0.400
    report["eval"]["student"] = [dict(report["eval"]["student"][0], seeds=seeds, scores=[0.5, 0.5, 0.5, 0.5])]
    teacher_row, student_row = pipeline_rows("run_c", report)
    assert teacher_row.endswith("| 0.25 [0.10, 0.40] | - | 4 |")
    assert student_row.endswith("| 0.25 [0.10, 0.40] | +0.000 ± 0.400 | 4 |")
    # a report without per-episode scores (older runs) has no paired column to give
    assert pipeline_rows("run_c", _report())[1].endswith("| - | 4 |")


def test_sweep_rows_give_each_seed_its_gap_and_their_mean():
    static = _report()["eval"]["student"][0]

    def seed_run(seed, score, gap):
        ev = dict(static, mean_score=score)
        pair = {"noise": static["noise"], "context_source": "commanded", "gap": gap, "gap_ci95": 0.08}
        return {"seed": seed, "train": {}, "eval": [ev], "paired": [pair]}

    runs = [seed_run(0, 0.6, -0.04), seed_run(1, 0.5, -0.14)]
    mean = seed_means(runs)
    assert len(mean) == 1 and mean[0]["seed_scores"] == [0.6, 0.5]
    assert mean[0]["mean_score"] == pytest.approx(0.55) and mean[0]["gap"] == pytest.approx(-0.09)
    sweep = {
        "field": "policy.context_noise",
        "runs": {"0.4": {**runs[0], "seeds": {"0": runs[0], "1": runs[1]}, "seed_mean": mean}},
    }
    rows = sweep_table(sweep)
    assert rows[2] == "| 0.4 | 0 | none 0 | commanded | 0.600 ± 0.100 | 0.25 | -0.040 ± 0.080 |"
    assert rows[3] == "| 0.4 | 1 | none 0 | commanded | 0.500 ± 0.100 | 0.25 | -0.140 ± 0.080 |"
    assert rows[4] == "| 0.4 | mean of 2 | none 0 | commanded | 0.550 (seeds 0.500–0.600) | - | -0.090 |"
    # a sweep recorded before seeds and pairing (no "seed", no "paired") keeps its rows, with "-" for both
    old = {"field": "policy.context", "runs": {"8": {"train": {}, "eval": [static]}}}
    assert sweep_table(old)[2] == "| 8 | - | none 0 | commanded | 0.500 ± 0.100 | 0.25 | - |"


def test_pipeline_rows_name_the_recorded_sampler():
    report = _report()
    report["eval"]["student"] = [
        dict(report["eval"]["student"][0], sampler={"method": "ddim", "num_steps": 10})
    ]
    rows = pipeline_rows("run_b", report)
    assert rows[0].startswith("| run_b | teacher (mlp, 10 steps) |")  # no sampler recorded: none named
    assert rows[1].startswith("| run_b | student (mlp, 10 steps, DDIM-10) |")
    report["eval"]["student"][0]["selection"] = {"num_candidates": 8, "mode_coef": -0.5}
    assert pipeline_rows("run_b", report)[1].startswith(
        "| run_b | student (mlp, 10 steps, DDIM-10, 8 draws, d=-0.5) |"
    )
    # what it trained on beyond the rollouts: a score filter and the further stores, by folder
    data = {"min_score": 0.9, "extra_paths": ["runs/r/demos/demos.zarr"]}
    report["config"]["student"] = dict(report["config"]["student"], data=data)
    assert pipeline_rows("run_b", report)[1].startswith(
        "| run_b | student (mlp, 10 steps, score ≥ 0.9, + demos, DDIM-10, 8 draws, d=-0.5) |"
    )
    # a recorded checkpoint step other than the last names the state evaluated
    report["eval"]["student"][0]["checkpoint"] = {"which": "best", "step": 5}
    report["eval"]["teacher"][0]["checkpoint"] = {"which": "latest", "step": 10}
    rows = pipeline_rows("run_b", report)
    assert rows[0].startswith("| run_b | teacher (mlp, 10 steps) |")
    assert rows[1].startswith("| run_b | student (mlp, step 5 of 10, score ≥ 0.9, + demos, DDIM-10,")


def test_update_results_doc_needs_markers(tmp_path):
    (tmp_path / "results.md").write_text("no markers")
    with pytest.raises(ValueError, match=r"results\.md lacks the <!-- results:start -->"):
        update_results_doc(tmp_path / "results.md", tmp_path)


def test_mjx_benchmark_and_fidelity_lines(tmp_path):
    run = tmp_path / "results" / "gpu"
    run.mkdir(parents=True)
    bench = {
        "device_kind": "H100", "cpu_count": 16, "jax": "0.0",
        "mjx": [{"batch": 4096, "steps_per_s": 335_000.0, "compile_s": 8.0}],
        "mjx_physics_variants": {"default": [{"batch": 4096, "steps_per_s": 335_000.0, "compile_s": 8.0}],
                                 "fast": [{"batch": 4096, "steps_per_s": 810_000.0, "compile_s": 7.0}]},
        "pymunk": {"one_core": {"workers": 1, "batch_per_worker": 64, "steps_per_s": 3300.0}},
        "eval": [{"policy": "p", "episodes": 100, "pymunk": {"wall_s": 12.0},
                  "mjx_first_call": {"wall_s": 9.0}, "mjx_second_call": {"wall_s": 3.0}},
                 {"policy": "p", "episodes": 100, "pymunk_second_call": {"wall_s": 12.0}, "mjx_physics": "fast",
                  "mjx_first_call": {"wall_s": 8.0}, "mjx_second_call": {"wall_s": 0.5}}],
    }  # fmt: skip
    side = {"n_episodes": 100, "mean_score_ci95": 0.05, "success_rate": 0.6}
    fid = {
        "device": "cuda:0",
        "open_loop": {"seeds": [1, 2], "summary": {"keypoint": {f"mean_at_{s}": 0.5 for s in (10, 50, 100, 300)}}},
        "closed_loop": {"checkpoint": "ck", "pymunk": {**side, "mean_score": 0.80}, "mjx": {**side, "mean_score": 0.81},
                        "score_gap": 0.01, "per_seed_score_correlation": 0.97},
    }  # fmt: skip
    (run / "bench_mjx_env.json").write_text(json.dumps(bench))
    (run / "mjx_fidelity.json").write_text(json.dumps(fid))
    doc = tmp_path / "results.md"
    doc.write_text(f"{START}\n{END}\n")
    body = update_results_doc(doc, tmp_path / "results")
    assert "| MJX twin, jitted scan | 4096 | 335,000 | 8.0 |" in body
    assert "pymunk 12.0 s" in body and "4.0× faster" in body
    # a named physics variant gets its own rows (its "default" repeats the twin's) and eval line
    assert "| MJX twin, physics `fast` | 4096 | 810,000 | 7.0 |" in body and "physics `default`" not in body
    assert "300 steps, MJX physics `fast`: pymunk 12.0 s (second call)" in body and "24.0× faster" in body
    assert "pymunk 0.800 ± 0.050 (success 0.60), MJX 0.810 ± 0.050" in body and "score gap +0.010" in body


def test_results_doc_is_current(monkeypatch):
    """The committed docs/results.md shows exactly what `python -m experiments results` renders from
    results/, and the README links to it."""
    from pathlib import Path

    from s2l_jax.eval.results_table import RESULTS_DOC, render

    root = Path(__file__).resolve().parents[1]
    monkeypatch.chdir(root)  # the table names its files relative to the repo root
    text = (root / RESULTS_DOC).read_text()
    block = text[text.index(START) + len(START) : text.index(END)]
    stale = f"{RESULTS_DOC} is stale: run `python -m experiments results`"
    assert block.strip() == render("results").strip(), stale
    assert f"]({RESULTS_DOC})" in (root / "README.md").read_text()


def test_notes_render_collapsed_with_their_headings_nested(tmp_path):
    run = tmp_path / "results" / "run_c"
    run.mkdir(parents=True)
    (run / "NOTE.md").write_text("**What ran.**\n\n## A section\n\ntext\n")
    doc = tmp_path / "results.md"
    doc.write_text(f"{START}\n{END}\n")
    body = update_results_doc(doc, tmp_path / "results")
    lines = body.splitlines()
    start = lines.index(f"<details><summary><b>run_c</b> ({run.as_posix()}/NOTE.md)</summary>")
    assert lines[start + 2 : start + 7] == ["**What ran.**", "", "#### A section", "", "text"]
    assert lines[start + 8] == "</details>"
    assert "\n## " not in body


def test_nest_headings_keeps_order_caps_at_h6_and_skips_code():
    text = "# a\n#### b\n##### c\n```\n# a shell comment\n```\nnot#heading"
    assert nest_headings(text) == "### a\n###### b\n###### c\n```\n# a shell comment\n```\nnot#heading"


def test_report_hardware_prefers_gpu_txt_then_the_machine_record(tmp_path):
    from s2l_jax.eval.results_table import report_hardware

    cpu = {"machine": {"backend": "cpu", "cpu": "AMD EPYC", "cores": 2, "devices": ["cpu"]}}
    gpu = {
        "machine": {"backend": "gpu", "cpu": "Intel Xeon", "cores": 16, "devices": ["NVIDIA H100 80GB HBM3"]}
    }
    assert report_hardware(cpu, tmp_path) == "AMD EPYC, 2 cores"
    assert report_hardware(gpu, tmp_path) == "NVIDIA H100 80GB HBM3"
    assert report_hardware({}, tmp_path) == "CPU"  # a report written before the record
    (tmp_path / "gpu.txt").write_text("NVIDIA H200, 143771 MiB\n")
    assert report_hardware(cpu, tmp_path) == "NVIDIA H200"
