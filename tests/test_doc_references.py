"""The README and docs/ name only paths that exist, run the commands CI runs, and say what the configs do."""

import pathlib
import re

from experiments.configs import pusht_s2l
from s2l_jax.pipeline.results_table import CLAIMS

ROOT = pathlib.Path(__file__).resolve().parents[1]
# a path in backquotes or a markdown link (relative to docs/ too), under one of the repo's top-level folders
_REF = re.compile(
    r"(?:`|\()(?:\.\./)?((?:results|benchmarks|docs|experiments/configs)/[A-Za-z0-9_./-]+?)(?:`|\)|:)"
)
# words of a lab diary, not of user documentation (spelled in pieces, so that this file does not match)
_PROCESS = re.compile(
    "|".join((r"_s[0-9]{2}\b", "this " + "session", "slow " + "hour", "session" + " [0-9]"))
)


def _references(text: str) -> set[str]:
    refs = set()
    for m in _REF.finditer(text):
        ref = m.group(1).rstrip("/.")
        if any(ch in ref for ch in "*{}") or ref.endswith("/X.py"):
            continue  # a pattern (`runs/pusht_s2l_cpu/report.{json,md,png}`), not one path
        refs.add(ref)
    return refs


def _docs() -> list[pathlib.Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def _not_yet_run() -> set[str]:
    """The headline claims' folders that no run has filled yet: named in the docs, absent on disk."""
    return {f"results/{c.folder}" for c in CLAIMS if not (ROOT / "results" / c.folder).exists()}


def test_the_docs_name_paths_at_all():
    # the pattern must find the docs' references, or the check below passes vacuously
    refs = _references((ROOT / "README.md").read_text())
    assert {
        "results/pusht_s2l_cpu_plus",
        "results/pusht_s2l_cpu",
        "docs/results.md",
        "docs/design.md",
    } <= refs
    assert len(refs) > 15
    # the results page links every plot of the curated folders
    results_refs = _references((ROOT / "docs" / "results.md").read_text())
    assert "results/pusht_s2l_cpu_plus/report.png" in results_refs and len(results_refs) > 10


def test_every_named_path_exists():
    planned = _not_yet_run()
    missing = {
        f"{doc.relative_to(ROOT)}: {ref}"
        for doc in _docs()
        for ref in _references(doc.read_text())
        if not (ROOT / ref).exists() and ref not in planned
    }
    assert not missing, "paths named in the docs that do not exist:\n" + "\n".join(sorted(missing))


def test_no_lab_diary_words_in_the_docs_or_the_result_notes():
    texts = [*_docs(), *sorted((ROOT / "results").glob("**/NOTE.md"))]
    hits = [f"{p.relative_to(ROOT)}: {m.group(0)}" for p in texts for m in _PROCESS.finditer(p.read_text())]
    assert not hits, "\n".join(hits)
    assert not (ROOT / "docs" / "status_history.md").exists()


def test_the_readme_quickstart_is_two_commands_and_ci_runs_the_second():
    readme = (ROOT / "README.md").read_text()
    assert len(readme.splitlines()) <= 200
    block = readme.split("## Quickstart", 1)[1].split("```bash\n", 1)[1].split("```", 1)[0]
    pipeline, tests = block.strip().splitlines()
    assert (
        pipeline
        == "pip install -e . && python -m experiments pipeline --config experiments/configs/pusht_s2l.py:cpu"
    )
    ci = (ROOT / ".ci" / "run").read_text().strip().splitlines()
    assert ci[-1] == tests == 'pip install -e ".[test]" && python -m pytest -q'


def test_the_readme_states_each_variants_deviations():
    """`paper`, `gpu` and `cpu` depart from the paper in scale only; `cpu_plus` adds the method deviations
    that the README lists field by field."""
    readme = (ROOT / "README.md").read_text()
    section = readme.split("## Deviations from the paper", 1)[1].split("\n## ", 1)[0]
    for variant in ("paper", "gpu", "cpu"):
        kinds = {d["kind"] for d in pusht_s2l.get_config(variant).deviations}
        assert kinds == {"scale"}, variant
        assert f"| `{variant}` | scale |" in section
    method = [d["field"] for d in pusht_s2l.get_config("cpu_plus").deviations if d["kind"] == "method"]
    assert method and all(f"`{field}`" in section for field in method), method
    assert "| `cpu_plus` | scale and method |" in section
