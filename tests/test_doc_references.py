"""Every results folder, benchmark script, config and doc page that the README and docs/ name exists."""

import pathlib
import re

ROOT = pathlib.Path(__file__).resolve().parents[1]
# a path in backquotes or a markdown link, under one of the repo's top-level folders
_REF = re.compile(r"(?:`|\()((?:results|benchmarks|docs|experiments/configs)/[A-Za-z0-9_./-]+?)(?:`|\)|:)")


def _references(text: str) -> set[str]:
    refs = set()
    for m in _REF.finditer(text):
        ref = m.group(1).rstrip("/.")
        if any(ch in ref for ch in "*{}") or ref.endswith("/X.py"):
            continue  # a pattern (`results/cpu_2core_can_unet{,_h4}`), not one path
        refs.add(ref)
    return refs


def _docs() -> list[pathlib.Path]:
    return [ROOT / "README.md", *sorted((ROOT / "docs").glob("*.md"))]


def test_the_docs_name_paths_at_all():
    # the pattern must find the docs' references, or the check below passes vacuously
    refs = _references((ROOT / "README.md").read_text())
    assert {"results/gpu_h100_s33", "docs/status_history.md", "docs/results.md"} <= refs
    assert len(refs) > 25
    assert len(_references((ROOT / "docs" / "results.md").read_text())) > 50


def test_every_named_path_exists():
    missing = {
        f"{doc.relative_to(ROOT)}: {ref}"
        for doc in _docs()
        for ref in _references(doc.read_text())
        if not (ROOT / ref).exists()
    }
    assert not missing, "paths named in the docs that do not exist:\n" + "\n".join(sorted(missing))
