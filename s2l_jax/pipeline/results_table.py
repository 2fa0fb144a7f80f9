"""Builds docs/results.md, the results page, from the JSON artifacts under `results/` (never typed by hand)."""

from __future__ import annotations

import json
import re
from pathlib import Path
from typing import Any

from s2l_jax.eval.metrics import format_mean_ci, paired_gaps

START, END = "<!-- results:start -->", "<!-- results:end -->"
# the page `python -m experiments results` rewrites between those markers (relative to the repo root)
RESULTS_DOC = "docs/results.md"
# DP's PyTorch U-Net on one H100 (as reported for DP), the baseline our benchmark rows are compared with.
DP_TORCH_MS = {"train": 23.0, "1": 470.0, "16": 481.0, "1600": 1124.0}


def _load(path: Path) -> dict[str, Any] | None:
    return json.loads(path.read_text()) if path.exists() else None


def nest_headings(text: str, levels: int = 2) -> str:
    """Markdown `text` with every heading `levels` deeper (at most h6), fenced code blocks left alone."""
    out, fenced = [], False
    for line in text.splitlines():
        if line.lstrip().startswith("```"):
            fenced = not fenced
        elif not fenced and (m := re.match(r"^(#{1,6}) ", line)):
            line = "#" * min(len(m.group(1)) + levels, 6) + line[len(m.group(1)) :]
        out.append(line)
    return "\n".join(out)


def note_block(note: Path) -> list[str]:
    """A run folder's NOTE.md as a collapsed block named after the folder, its headings nested two levels
    below the results page's own."""
    summary = f"<details><summary><b>{note.parent.name}</b> ({note.parent.as_posix()}/NOTE.md)</summary>"
    return [summary, "", nest_headings(note.read_text().strip()), "", "</details>", ""]


def pipeline_rows(name: str, report: dict[str, Any]) -> list[str]:
    """One row per (policy, noise, context source) of a pipeline report; a student's row also gives its
    gap to the teacher at the same noise, paired over their seeds, where both recorded per-episode scores."""
    cfg = report["config"]
    gaps = {
        (g["policy"], g["noise"]["kind"], g["noise"]["level"], g["context_source"]): g
        for g in paired_gaps(report)
    }
    rows = []
    for policy, results in report["eval"].items():
        base = policy.split("_")[0]  # "student_ddim3" is the student evaluated with 3-step DDIM
        model = cfg[base]["model"]["kind"]
        steps = cfg[base]["train"]["num_steps"]
        data = cfg[base].get("data", {})
        # what a policy trained on beyond its stage's own store: a score filter, further stores (by folder)
        trained = f", score ≥ {data['min_score']:g}" if data.get("min_score") else ""
        trained += "".join(f", + {Path(p).parent.name}" for p in data.get("extra_paths") or ())
        for r in results:
            ctx = r.get("context_source", "-") if cfg[base]["policy"]["context"] else "-"
            lo, hi = r["success_rate_ci95"]
            smp = r.get("sampler")  # reports that lack it sampled with the policy's own
            how = trained + (f", {smp['method'].upper()}-{smp['num_steps']}" if smp else "")
            if pick := r.get("selection"):  # decisions picked among several draws by kNN density
                how += f", {pick['num_candidates']} draws, d={pick['mode_coef']:g}"
            # the checkpoint evaluated, where the report records it and it is not the last step's
            saved = (r.get("checkpoint") or {}).get("step", steps)
            trained_for = f"{steps} steps" if saved == steps else f"step {saved} of {steps}"
            g = gaps.get((policy, r["noise"]["kind"], r["noise"]["level"], r.get("context_source", "-")))
            gap = format_mean_ci(g["gap"], g["gap_ci95"], signed=True) if g else "-"
            rows.append(
                f"| {name} | {policy} ({model}, {trained_for}{how}) | {r['noise']['kind']} {r['noise']['level']:g} | {ctx} | "
                f"{format_mean_ci(r['mean_score'], r['mean_score_ci95'])} | {r['success_rate']:.2f} [{lo:.2f}, {hi:.2f}] | "
                f"{gap} | {r['n_episodes']} |"
            )
    return rows


def benchmark_rows(bench: dict[str, Any]) -> list[str]:
    rows = []
    for r in bench["results"]:
        s = r["sample_ms"]
        cells = [f"{r['train_step_ms']:.1f}"] + [
            f"{s[b]:.1f}" if b in s else "-" for b in ("1", "16", "1600")
        ]
        # the floor is an H100 HBM figure, so the ratio only means something on a GPU
        on_gpu = bench.get("platform") == "gpu" and "floor_ratio_b1" in r
        ratio = f"{r['floor_ratio_b1']:.1f}" if on_gpu else "-"
        # batch-1 sampling at each tried scan unroll: the best one, e.g. "27.5 (5)"
        by_unroll = {u: ms["1"] for u, ms in r.get("sample_ms_by_unroll", {}).items() if "1" in ms}
        best = min(by_unroll.items(), key=lambda kv: kv[1]) if by_unroll else None
        cells.append(f"{best[1]:.1f} ({best[0]})" if best else "-")
        rows.append(f"| {r['variant']} | {r['params']:,} | " + " | ".join(cells) + f" | {ratio} |")
    return rows


def mjx_bench_lines(path: Path, bench: dict[str, Any]) -> list[str]:
    """The MJX-vs-pymunk throughput table and the evaluation wall times of `bench_mjx_env.py`."""
    out = [
        f"MJX Push-T throughput, {bench['device_kind']}, {bench['cpu_count']} CPU cores, jax {bench['jax']} "
        f"(`{path.as_posix()}`): control steps per second (each control step is the env's physics substeps).",
        "",
        "| env | B | steps/s | compile s |",
        "|---|---|---|---|",
    ]
    out += [
        f"| MJX twin, jitted scan | {r['batch']} | {r['steps_per_s']:,.0f} | {r['compile_s']:.1f} |"
        for r in bench["mjx"]
    ]
    # --physics-variants: the same batches under named physics ("default" repeats the rows above)
    for name, rows in bench.get("mjx_physics_variants", {}).items():
        if name == "default":
            continue
        out += [
            f"| MJX twin, physics `{name}` | {r['batch']} | {r['steps_per_s']:,.0f} | {r['compile_s']:.1f} |"
            for r in rows
        ]
    for r in bench.get("pymunk", {}).values():
        out.append(
            f"| pymunk, {r['workers']} process(es) | {r['batch_per_worker'] * r['workers']} | {r['steps_per_s']:,.0f} | - |"
        )
    evals = bench.get("eval", [])
    for e in [evals] if isinstance(evals, dict) else evals:
        # runs before pymunk was timed warm hold one pymunk call, its policy compile included
        warm = "pymunk_second_call" in e
        pymunk_s = e["pymunk_second_call" if warm else "pymunk"]["wall_s"]
        physics = f", MJX physics `{e['mjx_physics']}`" if "mjx_physics" in e else ""
        out += [
            "",
            f"Evaluation of {e['policy']}, {e['episodes']} episodes × 300 steps{physics}: pymunk {pymunk_s:.1f} s"
            f"{' (second call)' if warm else ' (with the policy compile)'}, "
            f"MJX {e['mjx_first_call']['wall_s']:.1f} s (first call, with compilation) / "
            f"{e['mjx_second_call']['wall_s']:.1f} s (second call): "
            f"{pymunk_s / e['mjx_second_call']['wall_s']:.1f}× faster.",
        ]
    return [*out, ""]


def sweep_table(sweep: dict[str, Any]) -> list[str]:
    """Markdown rows of a student sweep (`distill.sweep`): per value, the teacher rollouts it trained on
    (collection sweeps), its score at each env-noise level and context source with its paired gap to the
    run's teacher (where the sweep recorded one), and, where it trained several seeds, each seed's row and
    their mean."""
    field = sweep["field"]
    rows = [
        f"| {field} | seed | noise | context | mean score (95% CI) | success | − teacher, paired (95% CI) |",
        "|---|---|---|---|---|---|---|",
    ]
    where = lambda e: f"{e['noise']['kind']} {e['noise']['level']:g} | {e.get('context_source', '-')}"
    for value, r in sweep["runs"].items():
        if "rollouts" in r:
            ro = r["rollouts"]
            rows.append(
                f"| {value} | - | teacher rollouts | - | {ro['mean_score']:.3f} | {ro['success_rate']:.2f} | - |"
            )
        per_seed = r.get("seeds") or {str(r.get("seed", "-")): r}
        for seed, s in per_seed.items():
            gaps = {where(g): g for g in s.get("paired", [])}
            for e in s["eval"]:
                g = gaps.get(where(e))
                gap = format_mean_ci(g["gap"], g["gap_ci95"], signed=True) if g else "-"
                rows.append(
                    f"| {value} | {seed} | {where(e)} | {format_mean_ci(e['mean_score'], e['mean_score_ci95'])} | "
                    f"{e['success_rate']:.2f} | {gap} |"
                )
        for m in r.get("seed_mean", []):
            spread = f"{min(m['seed_scores']):.3f}–{max(m['seed_scores']):.3f}"
            gap = f"{m['gap']:+.3f}" if "gap" in m else "-"
            rows.append(
                f"| {value} | mean of {len(m['seed_scores'])} | {where(m)} | {m['mean_score']:.3f} "
                f"(seeds {spread}) | - | {gap} |"
            )
    return rows


def fidelity_lines(path: Path, fid: dict[str, Any]) -> list[str]:
    """Open-loop pose error and the closed-loop score gap of `mjx_fidelity.py`."""
    kp = fid["open_loop"]["summary"]["keypoint"]
    out = [
        f"MJX fidelity (`{path.as_posix()}`, {fid['device']}): open loop, expert commands replayed on "
        f"{len(fid['open_loop']['seeds'])} seeds, mean keypoint error {kp['mean_at_10']:.2f} / {kp['mean_at_50']:.2f} / "
        f"{kp['mean_at_100']:.2f} / {kp['mean_at_300']:.2f} px at steps 10 / 50 / 100 / 300."
    ]
    c = fid.get("closed_loop")
    if c:
        pm, mj = c["pymunk"], c["mjx"]
        out[0] += (
            f" Closed loop, `{c['checkpoint']}` on the same {pm['n_episodes']} test seeds: pymunk "
            f"{format_mean_ci(pm['mean_score'], pm['mean_score_ci95'])} (success {pm['success_rate']:.2f}), MJX "
            f"{format_mean_ci(mj['mean_score'], mj['mean_score_ci95'])} (success {mj['success_rate']:.2f}); score gap "
            f"{c['score_gap']:+.3f}, per-seed correlation {c['per_seed_score_correlation']:.3f}."
        )
    return [*out, ""]


def report_hardware(report: dict[str, Any], folder: Path) -> str:
    """What a pipeline report was measured on: the GPU named in the folder's gpu.txt (written by the GPU
    scripts), else the report's `machine` record ("AMD EPYC, 2 cores"; a GPU's device kind), else "CPU"
    (reports written before the record)."""
    if (folder / "gpu.txt").exists():
        return (folder / "gpu.txt").read_text().split(",")[0].strip()
    machine = report.get("machine")
    if not machine:
        return "CPU"
    if machine.get("backend") == "cpu":
        return f"{machine['cpu']}, {machine['cores']} cores"
    return str(machine["devices"][0])


def render(results_dir: str | Path) -> str:
    """Markdown for every `results/<run>/` folder: pipeline reports, denoiser and latency benchmarks."""
    results_dir = Path(results_dir)
    out: list[str] = []
    reports = sorted(results_dir.glob("*/report.json"))
    if reports:
        out += [
            "| run | policy | env noise | student context | mean score (95% CI) | success [95% CI] | − teacher, paired (95% CI) | episodes |",
            "|---|---|---|---|---|---|---|---|",
        ]
        for path in reports:
            report = _load(path)
            out += pipeline_rows(f"{path.parent.name} ({report_hardware(report, path.parent)})", report)
        out.append("")
        for path in reports:
            note = path.parent / "NOTE.md"
            if note.exists():
                out += note_block(note)
    # runs whose report was not written (e.g. cut short on a GPU lease) are described by their NOTE.md alone
    for note in sorted(results_dir.glob("*/NOTE.md")):
        if not (note.parent / "report.json").exists():
            out += note_block(note)
    for path in sorted(results_dir.glob("*/sweep*.json")):
        sweep = _load(path)
        if "runs" in sweep and "field" in sweep:  # student sweeps (the MJX contact sweeps are not)
            out += [
                f"Student sweep over `{sweep['field']}` (`{path.as_posix()}`):",
                "",
                *sweep_table(sweep),
                "",
            ]
    for path in sorted(results_dir.glob("*/bench_denoisers*.json")):
        bench = _load(path)
        flags = f", XLA_FLAGS `{bench['xla_flags']}`" if bench.get("xla_flags") else ""
        out += [
            f"Denoiser benchmark, {bench['device_kind']}, jax {bench['jax_version']}{flags} (`{path.as_posix()}`); "
            f"DP's PyTorch U-Net on an H100: train {DP_TORCH_MS['train']:g} ms, 100-step sample "
            f"{DP_TORCH_MS['1']:g} / {DP_TORCH_MS['16']:g} / {DP_TORCH_MS['1600']:g} ms at batch 1 / 16 / 1600.",
            "",
            "| denoiser | params | train step ms (b=256) | sample ms b=1 | b=16 | b=1600 | b=1, best scan unroll (u) | b=1 / H100 bandwidth floor |",
            "|---|---|---|---|---|---|---|---|",
            *benchmark_rows(bench),
            "",
        ]
    for path in sorted(results_dir.glob("*/bench_mjx_env*.json")):
        out += mjx_bench_lines(path, _load(path))
    for path in sorted(results_dir.glob("*/mjx_fidelity*.json")):
        out += fidelity_lines(path, _load(path))
    for path in sorted(results_dir.glob("*/bench_latency.json")):
        lat = _load(path)
        s, t = lat["student"]["ms"], lat["teacher"]
        pred = lat["student"].get("predicted_horizon")
        pred = f", predicts {pred}" if pred else ""
        out += [
            f"Decision latency, {lat['device_kind']} (`{path.as_posix()}`): student (c=8, executes 1{pred}, "
            f"{lat['student']['model']['kind']}) {s['1']:.2f} / {s['3']:.2f} / {s['100']:.2f} ms per env step at "
            f"k = 1 / 3 / 100 DDIM steps; teacher ({t['model']['kind']}, N=16 candidates × 100 DDPM steps + "
            f"selection) {t['ms_per_chunk']:.1f} ms per chunk = {t['ms_per_env_step']:.2f} ms per env step.",
            "",
        ]
    return "\n".join(out).rstrip() + "\n"


def update_results_doc(doc: str | Path, results_dir: str | Path) -> str:
    """Replaces the text between the results markers of the markdown file `doc` (the repo's
    docs/results.md) with `render(results_dir)`, and returns that text."""
    doc = Path(doc)
    text = doc.read_text()
    if START not in text or END not in text:
        raise ValueError(f"{doc} lacks the {START} ... {END} markers")
    body = render(results_dir)
    new = re.sub(
        re.escape(START) + ".*?" + re.escape(END), lambda _: f"{START}\n{body}{END}", text, flags=re.S
    )
    doc.write_text(new)
    return body
