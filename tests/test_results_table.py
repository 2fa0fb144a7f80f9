"""The README's headline table and docs/results.md are rebuilt from results/*/, and only between markers."""

import json
from pathlib import Path

import pytest

from s2l_jax.pipeline.results_table import (
    CLAIMS,
    END,
    HEADLINE_END,
    HEADLINE_START,
    README,
    RESULTS_DOC,
    START,
    Claim,
    figure_lines,
    folder_summary,
    host_devices_lines,
    host_devices_summary,
    latency_summary,
    mjx_speed_summary,
    multi_model_lines,
    multi_model_summary,
    nest_headings,
    note_fields,
    pipeline_rows,
    ranking_lines,
    ranking_summary,
    render,
    render_headline,
    report_summary,
    sweep_summary,
    sweep_table,
    unet_summary,
    update_headline,
    update_results_doc,
    wall_lines,
)
from s2l_jax.pipeline.sweep import seed_means

ROOT = Path(__file__).resolve().parents[1]
NOTE = """# A run

What it shows, in one sentence.

- command: `python -m experiments pipeline --config experiments/configs/pusht_s2l.py:smoke`
- commit: `abc1234`
- machine: 2-core CPU
- date: 2026-12-24
- verdict: student level with teacher
"""


def _result(score, seeds=None, scores=None, kind="none", level=0.0, ctx="commanded"):
    r = {
        "noise": {"kind": kind, "level": level},
        "context_source": ctx,
        "mean_score": score,
        "mean_score_ci95": 0.1,
        "success_rate": 0.25,
        "success_rate_ci95": [0.1, 0.4],
        "n_episodes": 4,
    }
    if seeds is not None:
        r.update(seeds=seeds, scores=scores)
    return r


def _report():
    cfg = {"model": {"kind": "mlp"}, "train": {"num_steps": 10}, "policy": {"context": 0}}
    return {
        "config": {"teacher": cfg, "student": cfg},
        "eval": {"teacher": [_result(0.5)], "student": [_result(0.5)]},
    }


def _paired_report():
    """Teacher, closed-loop teacher and student on the same 4 seeds, static and at `bid` 1."""
    seeds = [10, 11, 12, 13]
    report = _report()
    report["eval"] = {
        "teacher": [_result(0.5, seeds, [1.0, 0.5, 0.5, 0.0]), _result(0.4, seeds, [0.4] * 4, "bid", 1.0)],
        "teacher_closed": [_result(0.25, seeds, [0.25] * 4)],
        # per seed against the teacher: -0.5, 0, 0, +0.5 → mean 0, half-width 1.96 · sqrt(1/6) / 2 = 0.400
        "student": [_result(0.5, seeds, [0.5] * 4), _result(0.6, seeds, [0.7, 0.5, 0.6, 0.6], "bid", 1.0)],
    }
    return report


def _claim_folder(results, name, report=None, note=NOTE):
    folder = results / name
    folder.mkdir(parents=True)
    (folder / "NOTE.md").write_text(note)
    if report is not None:
        (folder / "report.json").write_text(json.dumps(report))
    return folder


def test_update_results_doc_replaces_only_the_marked_block(tmp_path):
    _claim_folder(tmp_path / "results", "run_a", _report())
    doc = tmp_path / "results.md"
    doc.write_text(f"intro\n{START}\nstale\n{END}\noutro\n")
    body = update_results_doc(doc, tmp_path / "results", (Claim("run_a", "a claim", "`x.py:smoke`", "CPU"),))
    text = doc.read_text()
    assert text.startswith("intro\n") and text.endswith("outro\n") and "stale" not in text
    assert "| teacher (mlp, 10 steps) | none 0 | - | 0.500 ± 0.100 | 0.25 [0.10, 0.40] | - | - | 4 |" in body
    # the folder's NOTE.md opens its section, one heading level below the page's title
    assert "## A run\n\nWhat it shows, in one sentence." in body


def test_student_rows_give_their_paired_gaps_to_both_teachers():
    rows = pipeline_rows(_paired_report())
    assert rows[0].endswith("| 0.25 [0.10, 0.40] | - | - | 4 |")  # the teacher has no gap to itself
    student_static = next(r for r in rows if r.startswith("| student") and "| none 0 |" in r)
    # closed-loop teacher 0.25 on every seed → the student is +0.25 with no spread
    assert student_static.endswith("| 0.25 [0.10, 0.40] | +0.000 ± 0.400 | +0.250 ± 0.000 | 4 |")
    # no closed-loop evaluation at `bid` 1: that gap is "-"; per seed +0.3, +0.1, +0.2, +0.2 against 0.4
    student_bid = next(r for r in rows if r.startswith("| student") and "| bid 1 |" in r)
    assert "| +0.200 ± 0.080 | - | 4 |" in student_bid
    # a report without per-episode scores has no paired column to give
    assert pipeline_rows(_report())[1].endswith("| - | - | 4 |")


def test_bid_means_relabels_the_noise_of_folders_measured_before_the_split():
    rows = pipeline_rows(_paired_report(), bid_means="bid_step")
    assert any("| bid_step 1 |" in r for r in rows) and not any("| bid 1 |" in r for r in rows)
    summary = report_summary(_paired_report(), bid_means="bid_step")
    assert summary == (
        "static: teacher 0.500, closed-loop teacher 0.250, student 0.500 (paired gap +0.000 ± 0.400); "
        "`bid_step` 1: teacher 0.400, student 0.600 (paired gap +0.200 ± 0.080)"
    )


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
    assert rows[2] == "| 0.4 | 0 | none 0 | commanded | 0.600 ± 0.100 | 0.25 | -0.040 ± 0.080 | - |"
    assert rows[3] == "| 0.4 | 1 | none 0 | commanded | 0.500 ± 0.100 | 0.25 | -0.140 ± 0.080 | - |"
    assert rows[4] == "| 0.4 | mean of 2 | none 0 | commanded | 0.550 (seeds 0.500–0.600) | - | -0.090 | - |"
    # a seed's gap to the run's own student fills the last column
    runs[1]["minus_run_student"] = [{**runs[1]["paired"][0], "gap": 0.017, "gap_ci95": 0.02}]
    assert sweep_table(sweep)[3].endswith("| -0.140 ± 0.080 | +0.017 ± 0.020 |")
    # a sweep recorded before seeds and pairing (no "seed", no "paired") keeps its rows, with "-" for both
    old = {"field": "policy.context", "runs": {"8": {"train": {}, "eval": [static]}}}
    assert sweep_table(old)[2] == "| 8 | - | none 0 | commanded | 0.500 ± 0.100 | 0.25 | - | - |"


def test_pipeline_rows_name_the_recorded_sampler_rule_data_and_checkpoint():
    report = _report()
    report["eval"]["student"] = [dict(_result(0.5), sampler={"method": "ddim", "num_steps": 10})]
    rows = pipeline_rows(report)
    assert rows[0].startswith("| teacher (mlp, 10 steps) |")  # no sampler recorded: none named
    assert rows[1].startswith("| student (mlp, 10 steps, DDIM-10) |")
    report["eval"]["student"][0]["selection"] = {"num_candidates": 8, "mode_coef": -0.5}
    assert pipeline_rows(report)[1].startswith(
        "| student (mlp, 10 steps, DDIM-10, 8 draws by density, d=-0.5) |"
    )
    report["eval"]["student"][0]["selection"] = {"num_candidates": 4, "mode_coef": 0.0, "pick": "farthest"}
    assert pipeline_rows(report)[1].startswith("| student (mlp, 10 steps, DDIM-10, farthest of 4 draws) |")
    # what it trained on beyond the rollouts: a score filter and the further stores, by folder
    data = {"min_score": 0.9, "extra_paths": ["runs/r/demos/demos.zarr"]}
    report["config"]["student"] = dict(report["config"]["student"], data=data)
    assert pipeline_rows(report)[1].startswith(
        "| student (mlp, 10 steps, score ≥ 0.9, + demos, DDIM-10, farthest of 4 draws) |"
    )
    # a recorded checkpoint step other than the last names the state evaluated
    report["eval"]["student"][0]["checkpoint"] = {"which": "best", "step": 5}
    report["eval"]["teacher"][0]["checkpoint"] = {"which": "latest", "step": 10}
    rows = pipeline_rows(report)
    assert rows[0].startswith("| teacher (mlp, 10 steps) |")
    assert rows[1].startswith("| student (mlp, step 5 of 10, score ≥ 0.9, + demos, DDIM-10,")


def test_update_needs_markers(tmp_path):
    (tmp_path / "results.md").write_text("no markers")
    with pytest.raises(ValueError, match=r"results\.md lacks the <!-- results:start -->"):
        update_results_doc(tmp_path / "results.md", tmp_path)
    with pytest.raises(ValueError, match=r"results\.md lacks the <!-- headline:start -->"):
        update_headline(tmp_path / "results.md", tmp_path)


def test_headline_rows_carry_the_report_numbers_and_the_note_verdict(tmp_path):
    results = tmp_path / "results"
    _claim_folder(results, "measured", _paired_report())
    claims = (
        Claim("measured", "S2L on a toy", "`pusht_s2l.py:smoke`", "CPU", "bid_step"),
        Claim("figures/fig9", "Fig. 9", "`pusht_sweep.py:seed`", "GPU"),
    )
    readme = tmp_path / "README.md"
    readme.write_text(f"top\n{HEADLINE_START}\nold\n{HEADLINE_END}\nbottom\n")
    update_headline(readme, results, claims)
    lines = readme.read_text().splitlines()
    assert lines[0] == "top" and lines[-1] == "bottom" and "old" not in lines
    assert lines[4] == (
        "| S2L on a toy | `pusht_s2l.py:smoke` | CPU | static: teacher 0.500, closed-loop teacher 0.250, "
        "student 0.500 (paired gap +0.000 ± 0.400); `bid_step` 1: teacher 0.400, student 0.600 "
        "(paired gap +0.200 ± 0.080) | student level with teacher | `results/measured/` |"
    )
    # a claim whose folder is not there yet says so, and names the folder it will fill
    assert lines[5] == (
        "| Fig. 9 | `pusht_sweep.py:seed` | GPU | not yet run | not yet tested under the paper's conditions "
        "| `results/figures/fig9/` |"
    )


def test_benchmark_summaries_carry_their_numbers(tmp_path):
    lat = {
        "variant": "cpu", "student_rule": {"selection": {"num_candidates": 4, "pick": "farthest"},
                                          "sampler": {"method": "ddim", "num_steps": 3}, "ms": 6.454},
        "teacher": {"ms_per_chunk": 447.83, "ms_per_env_step": 55.98},
    }  # fmt: skip
    assert latency_summary([(tmp_path / "l.json", lat)]) == (
        "`cpu` models: student (farthest of 4 DDIM-3 draws) 6.45 ms per step, teacher 447.8 ms per chunk "
        "(55.98 ms per step)"
    )
    b1 = [{"results": [{"resample_impl": "xla", "ms": 28.0}, {"resample_impl": "matmul", "ms": 24.93}]},
          {"results": [{"resample_impl": "matmul", "ms": 24.45}]}]  # fmt: skip
    prof = [{"ms": {"scan16": {"median": 4.8696}}}]
    assert unet_summary(b1, prof) == (
        "train step 4.87 ms (16 fused per call; DP 23 ms); batch-1 100-step sample 24.45–24.93 ms (DP 470 ms)"
    )
    row = {"batch": 4096, "steps_per_s": 926_890.4, "compile_s": 8.4}
    bench = {
        "mjx_physics_variants": {"default": [row], "fast": [dict(row, steps_per_s=2_246_461.9)]},
        "device_kind": "NVIDIA H100 80GB HBM3",
    }
    ev = {"episodes": 100, "pymunk_second_call": {"wall_s": 13.8}, "mjx_second_call": {"wall_s": 0.56},
          "policy": "untrained smoke student (mlp, ddim 1)"}  # fmt: skip
    other = {
        "mjx": [dict(row, batch=64)],
        "eval": [dict(ev, mjx_physics="fast")],
        "device_kind": "NVIDIA H200",
    }
    assert mjx_speed_summary([bench, other]) == (
        "B=4096: 926,890 steps/s `default` (H100), 2,246,462 steps/s `fast` (H100); 100-episode evaluation "
        "vs pymunk: 24.6× `fast` (untrained smoke student, H200)"
    )
    (tmp_path / "empty").mkdir()
    with pytest.raises(ValueError, match="no result file the table knows"):
        folder_summary(tmp_path / "empty", Claim("empty", "-", "-", "-"))


def test_a_sweep_folder_shows_each_values_gaps_to_the_teacher_and_the_runs_student(tmp_path):
    noise = {"kind": "none", "level": 0.0}
    ev = {"noise": noise, "context_source": "commanded", "mean_score": 0.895, "mean_score_ci95": 0.02,
          "success_rate": 0.69}  # fmt: skip
    gap = lambda g, ci, **k: {"noise": noise, "context_source": "commanded", "gap": g, "gap_ci95": ci, **k}
    run = {"seed": 0, "eval": [ev, dict(ev, context_source="executed")],
           "paired": [gap(-0.052, 0.023, baseline="teacher"), gap(-0.085, 0.019, baseline="teacher_closed")],
           "minus_run_student": [gap(-0.017, 0.02)]}  # fmt: skip
    sweep = {"field": "train.num_epochs", "runs": {"83": run}}
    want = "train.num_epochs=83, noise 0: student 0.895 (− teacher -0.052 ± 0.023; − run's student -0.017 ± 0.020)"
    assert sweep_summary(sweep) == want  # the executed context is not the headline's
    folder = _claim_folder(tmp_path / "results", "epochs")
    (folder / "sweep.json").write_text(json.dumps(sweep))
    assert folder_summary(folder, Claim("epochs", "-", "-", "-")) == want


def test_multi_model_rows_divide_by_one_models_time(tmp_path):
    row = lambda k, multi, sep: {"K": k, "multi_ms_per_call": multi, "separate_ms_per_call": sep,
                                 "speedup": sep / multi}  # fmt: skip
    bench = {"device_kind": "NVIDIA H200", "jax_version": "0.0", "num_params": 66_127_362, "batch_size": 256,
             "steps_per_call": 20, "iters": 3, "results": [row(1, 75.0, 75.6), row(4, 138.0, 290.0)]}  # fmt: skip
    assert multi_model_summary([bench]) == (
        "K=4: 138.0 ms per 20 steps, 1.84× one model (75.0 ms), 2.10× faster than 4 separate (H200)"
    )
    lines = multi_model_lines(Path("b.json"), bench)
    assert lines[0].startswith("`b.json` (NVIDIA H200, jax 0.0, 66,127,362 parameters, batch 256")
    assert lines[4:6] == ["| 1 | 75.0 | 75.6 | 1.01× |", "| 4 | 138.0 | 290.0 | 2.10× |"]


def test_host_device_rows_give_both_times_and_the_speedup():
    case = lambda one, cores, d: {"rows": 50, "devices": d, "ms": {"one_device": one, "cores": cores},
                                  "speedup": one / cores, "action_max_diff_px": 0.0}  # fmt: skip
    train = {"devices": 2, "ms_per_step": {"one_device": 99.0, "cores": 98.0}, "speedup": 99 / 98}
    bench = {"cpu": "x86_64", "usable_cores": 2, "cpu_devices": 2, "jax_version": "0.0", "iters": 7,
             "cases": {"teacher_closed_loop_50": case(1100.0, 625.0, 2), "teacher_train_step": train}}  # fmt: skip
    assert host_devices_summary(bench) == (
        "2 devices: teacher, 50 envs (closed-loop evaluation): 1100 → 625 ms (1.76×); "
        "train step, data-parallel (not used): 99 → 98 ms (1.01×)"
    )
    lines = host_devices_lines(Path("h.json"), bench)
    assert lines[0] == "`h.json`, x86_64, 2 cores, jax 0.0, median of 7 alternating calls:"
    assert lines[4] == "| teacher, 50 envs (closed-loop evaluation) | 2 | 1100.0 | 625.0 | 1.76× | 0 px |"


def test_mjx_benchmark_and_fidelity_lines(tmp_path):
    run = tmp_path / "results" / "twin"
    bench = {
        "device_kind": "H100", "cpu_count": 16, "jax": "0.0",
        "mjx_physics_variants": {"default": [{"batch": 4096, "steps_per_s": 335_000.0, "compile_s": 8.0}],
                                 "fast": [{"batch": 4096, "steps_per_s": 810_000.0, "compile_s": 7.0}]},
        "pymunk": {"one_core": {"workers": 1, "batch_per_worker": 64, "steps_per_s": 3300.0}},
        "eval": [{"policy": "p", "episodes": 100, "pymunk_second_call": {"wall_s": 12.0}, "mjx_physics": "fast",
                  "mjx_first_call": {"wall_s": 8.0}, "mjx_second_call": {"wall_s": 0.5}}],
    }  # fmt: skip
    side = {"n_episodes": 100, "mean_score_ci95": 0.05, "success_rate": 0.6}
    fid = {
        "device": "cpu:0",
        "one_step": {"keypoint_error_mean_px": 0.0167, "keypoint_error_p90_px": 0.0233},
        "open_loop": {"seeds": [1, 2], "summary": {"keypoint": {f"mean_at_{s}": 0.5 for s in (10, 50, 100, 300)}}},
        "closed_loop": {"checkpoint": "ck", "pymunk": {**side, "mean_score": 0.80}, "mjx": {**side, "mean_score": 0.81},
                        "score_gap": 0.01, "per_seed_score_correlation": 0.97},
    }  # fmt: skip
    _claim_folder(tmp_path / "results", "twin")
    (run / "bench_mjx_env.json").write_text(json.dumps(bench))
    (run / "mjx_fidelity_fast.json").write_text(json.dumps(fid))
    body = render(tmp_path / "results", (Claim("twin", "twin", "-", "-"),))
    assert "| MJX twin, `default` physics | 4096 | 335,000 | 8.0 |" in body
    assert "| MJX twin, `fast` physics | 4096 | 810,000 | 7.0 |" in body
    assert "twin physics `fast`: pymunk 12.0 s, twin 8.0 s" in body and "24.0× faster" in body
    assert (
        "`mjx_fidelity_fast.json` (twin physics `fast`, cpu:0): one control step from pymunk's states errs 0.017 px"
        in body
    )
    assert "pymunk 0.800 ± 0.050, twin 0.810 ± 0.050; gap +0.010, per-seed correlation 0.970" in body
    # the fidelity files are what the folder's headline cell summarizes
    assert folder_summary(run, Claim("twin", "-", "-", "-")) == (
        "100 test seeds; `fast` physics: pymunk 0.800, twin 0.810 (gap +0.010, per-seed r 0.97)"
    )
    # with --warm, the compiled evaluations' speeds join the cell
    fid["closed_loop"] |= {"workers": 16}
    fid["closed_loop"]["pymunk"]["episodes_per_s_warm"] = 10.4
    fid["closed_loop"]["mjx"]["episodes_per_s_warm"] = 16.4
    (run / "mjx_fidelity_fast.json").write_text(json.dumps(fid))
    assert folder_summary(run, Claim("twin", "-", "-", "-")).endswith(
        "; 16.4 episodes/s on the twin against 10.4 on pymunk (16 processes), compiled"
    )


def test_the_committed_tables_are_current(monkeypatch):
    """docs/results.md and the README's headline table show exactly what `python -m experiments results`
    renders from results/, and the README links to the results page."""
    monkeypatch.chdir(ROOT)  # the tables name their files relative to the repo root
    stale = "{} is stale: run `python -m experiments results`"
    for doc, (start, end), fn in (
        (RESULTS_DOC, (START, END), render),
        (README, (HEADLINE_START, HEADLINE_END), render_headline),
    ):
        text = (ROOT / doc).read_text()
        assert text[text.index(start) + len(start) : text.index(end)].strip() == fn("results").strip(), (
            stale.format(doc)
        )
    assert f"]({RESULTS_DOC})" in (ROOT / README).read_text()


def test_results_holds_only_the_claims_folders_each_with_its_note():
    """Curation: every folder under results/ is a headline claim's, and each says how it was measured."""
    claimed = {c.folder for c in CLAIMS}
    folders = {
        p.parent.relative_to(ROOT / "results").as_posix()
        for p in (ROOT / "results").glob("*/**/*")
        if p.is_file()
    }
    assert folders and folders <= claimed, f"folders no headline claim names: {sorted(folders - claimed)}"
    assert not list((ROOT / "results").rglob("*.py")), "lab scripts belong in git history, not in results/"
    for folder in folders:
        fields = note_fields(ROOT / "results" / folder / "NOTE.md")
        assert {"command", "commit", "machine", "date", "verdict"} <= set(fields), folder
    # the main job's row carries its report's numbers
    cpu_plus = folder_summary(
        ROOT / "results" / "pusht_s2l_cpu_plus", next(c for c in CLAIMS if c.folder == "pusht_s2l_cpu_plus")
    )
    assert cpu_plus.startswith(
        "static: teacher 0.643, student 0.777 (paired gap +0.133 ± 0.090); `bid_step` 1:"
    )


def test_note_fields_keep_repeated_keys(tmp_path):
    note = tmp_path / "NOTE.md"
    note.write_text(NOTE + "- command: `second`\n")
    fields = note_fields(note)
    assert fields["command"].endswith("; `second`") and fields["verdict"] == "student level with teacher"


def test_nest_headings_keeps_order_caps_at_h6_and_skips_code():
    text = "# a\n#### b\n##### c\n```\n# a shell comment\n```\nnot#heading"
    assert nest_headings(text) == "### a\n###### b\n###### c\n```\n# a shell comment\n```\nnot#heading"


def test_ranking_and_wall_lines_carry_their_numbers(tmp_path):
    rank = {
        "run": "runs/r", "stage": "student", "device": "TFRT_CPU_0", "cheap_episodes": 20, "full_episodes": 100,
        "val_seed_start": 200000, "steps": [10, 20, 30], "spearman": 0.5, "cheap_pick_step": 30,
        "full_pick_step": 20, "pick_gap": {"mean": -0.012, "ci95": [-0.04, 0.016]},
        "points": [{"cheap": 0.1, "full": 0.2}, {"cheap": 0.2, "full": 0.31}, {"cheap": 0.3, "full": 0.298}],
    }  # fmt: skip
    assert ranking_summary(rank) == (
        "3 validation points of the student: Spearman 0.50 between 20- and 100-episode scores; the cheap pick "
        "(step 30) scores 0.298 in full, the full pick (step 20) 0.310; paired gap -0.012 [-0.040, +0.016]"
    )
    assert ranking_lines(tmp_path / "validation_ranking.json", rank)[-2] == "| 30 | 0.300 | 0.298 |"
    q = lambda m, n: {"median": m, "p90": 2 * m, "max": 3 * m, "n": n}
    twin = lambda m: {
        "one_step_keypoint_px": {"contact": q(m, 40), "wall_contact": q(10 * m, 4), "across_wall": q(m, 0)},
        "open_loop_keypoint_px": {"10": {"mean": m}, "50": {"mean": 2 * m}, "100": {"mean": 3 * m}},
    }
    walls = {"device": "cpu", "variants": {"old": {}, "new": {}},
             "kinds": {"random": {"episodes": 16, "steps": 120, "old": twin(1.0), "new": twin(0.5)}}}  # fmt: skip
    lines = wall_lines(tmp_path / "mjx_walls.json", walls)
    assert (
        lines[4]
        == "| random, 16 × 120 | `old` | 1.00 / 2.00 (n 40) | 10.00 / 20.00 (n 4) | - | 1.00 / 2.00 / 3.00 |"
    )
    assert (
        lines[5]
        == "| random, 16 × 120 | `new` | 0.50 / 1.00 (n 40) | 5.00 / 10.00 (n 4) | - | 0.50 / 1.00 / 1.50 |"
    )


def test_figure_summary_and_rows_carry_the_verdict_gaps(tmp_path):
    from s2l_jax.pipeline.figures import figure_rows, verdicts

    def cell(policy, kind, level, scores):
        ev = {"noise": {"kind": kind, "level": level}, "context_source": "commanded", "scores": scores,
              "successes": [x > 0.95 for x in scores], "seeds": [1, 2]}  # fmt: skip
        return {"setting": {}, "policy": policy, "eval": ev, "teacher_seed": 0, "student_seed": 0}

    rows = figure_rows([
        cell("teacher", "none", 0.0, [1.0, 0.8]), cell("student", "none", 0.0, [0.9, 0.7]),
        cell("teacher", "bid", 1.0, [0.5, 0.3]), cell("teacher_closed", "bid", 1.0, [1.0, 0.9]),
        cell("student", "bid", 1.0, [0.8, 0.6]),
    ])  # fmt: skip
    fig = {"rows": rows, "verdicts": verdicts(rows), "teacher_seeds": [0], "student_seeds": [0],
           "device": "H200", "commit": "abc1234"}  # fmt: skip
    (tmp_path / "figure.json").write_text(json.dumps(fig))
    summary = folder_summary(tmp_path, Claim("figures/fig4_pusht", "-", "-", "-"))
    # both gaps are exact: the student is 0.1 below the teacher on each seed static, 0.3 above under bid 1
    assert summary.startswith(
        "static: student − teacher -0.100 ± 0.000; bid 1: +0.300 ± 0.000 (vs closed loop -0.250 ± 0.098); "
        "1 teacher × 1 student seeds, ≤ 2 episodes; [figure.png]"
    )
    lines = figure_lines(tmp_path / "figure.json", fig)
    assert (
        "| - | student | bid 1 | commanded | 0.700 ± 0.196 | 0.00 [0.00, 0.66] | 2 | +0.300 ± 0.000 "
        "| -0.250 ± 0.098 |"
    ) in lines
