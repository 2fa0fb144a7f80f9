"""The README results section is rebuilt from result JSON files, and only between its markers."""

import json

import pytest

from s2l_jax.eval.results_table import END, START, update_readme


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


def test_update_readme_replaces_only_the_marked_block(tmp_path):
    (tmp_path / "results" / "run_a").mkdir(parents=True)
    (tmp_path / "results" / "run_a" / "report.json").write_text(json.dumps(_report()))
    readme = tmp_path / "README.md"
    readme.write_text(f"intro\n{START}\nstale\n{END}\noutro\n")
    body = update_readme(readme, tmp_path / "results")
    text = readme.read_text()
    assert text.startswith("intro\n") and text.endswith("outro\n") and "stale" not in text
    assert "| run_a (CPU) | teacher (mlp, 10 steps) | none 0 | - | 0.500 ± 0.100 | 0.25 [0.10, 0.40] | 4 |" in body


def test_update_readme_needs_markers(tmp_path):
    (tmp_path / "README.md").write_text("no markers")
    with pytest.raises(ValueError, match="markers"):
        update_readme(tmp_path / "README.md", tmp_path)
