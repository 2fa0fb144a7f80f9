"""The README's headline table and docs/results.md, built from the curated folders under `results/`."""

from __future__ import annotations

import json
import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from s2l_jax.eval.metrics import format_mean_ci, paired_gaps
from s2l_jax.pipeline.figure_curves import curve_series, sweep_values

START, END = "<!-- results:start -->", "<!-- results:end -->"
HEADLINE_START, HEADLINE_END = "<!-- headline:start -->", "<!-- headline:end -->"
# the files `python -m experiments results` rewrites between those markers (relative to the repo root)
RESULTS_DOC, README = "docs/results.md", "README.md"
# DP's PyTorch U-Net on one H100 (as reported for DP), what the U-Net speed rows are read against
DP_TORCH_MS = {"train": 23.0, "1": 470.0, "16": 481.0, "1600": 1124.0}
NOT_RUN = "not yet run"
NOT_TESTED = "not yet tested under the paper's conditions"


@dataclass(frozen=True)
class Claim:
    """One headline row: what is claimed, the config that measures it, and its folder under `results/`.
    `bid_means` is the noise kind the folder's files mean by "bid" ("bid_step" for files written before
    `bid` became BID's per-decision runner)."""

    folder: str
    claim: str
    config: str
    hardware: str
    bid_means: str = "bid"


FIGURE = "results/figures/{}/figure.png"
# every folder under results/ is one of these, in this order; the paper's figures go to results/figures/<name>/
# fmt: off
CLAIMS: tuple[Claim, ...] = (
    Claim("pusht_s2l_cpu", "Push-T S2L as published, at CPU scale", "`pusht_s2l.py:cpu`", "2 CPU cores"),
    Claim("lift_s2l_cpu", "Lift S2L as published, at CPU scale", "`lift_s2l.py:cpu`", "2 CPU cores"),
    Claim("pusht_s2l_cpu_plus", "Push-T S2L plus method deviations", "`pusht_s2l.py:cpu_plus`", "2 CPU cores", "bid_step"),
    Claim("pusht_s2l_gpu_bid_step", "Push-T S2L at GPU scale", "`pusht_s2l.py:gpu`", "1× H100", "bid_step"),
    Claim("validation_ranking_cpu", "Cheap validation picks checkpoints as a full evaluation does", "`benchmarks/validation_ranking.py`", "2 CPU cores"),
    Claim("figures/fig2a", "Fig. 2a: with more data, context replaces chunks", "`figures.py:fig2a`", "GPU"),
    Claim("figures/fig2b", "Fig. 2b: student beats teacher as env noise grows", "`figures.py:fig2b`", "GPU"),
    Claim("figures/fig3a", "Fig. 3a: context noise σ ≤ 0.2 helps", "`figures.py:fig3a`", "GPU"),
    Claim("figures/fig3b", "Fig. 3b: more mode seeking (larger d) helps", "`figures.py:fig3b`", "GPU"),
    Claim("figures/fig4_pusht", "Fig. 4 (Push-T): student ≈ teacher static, better stochastic", "`figures.py:fig4_pusht`", "GPU"),
    Claim("figures/fig4", "Fig. 4 (Push-T, Lift, Can, Square): the same, per task", "`figures.py:fig4`", "GPU"),
    Claim("mjx_twin_fidelity", "MJX twin scores as pymunk Push-T does", "`benchmarks/mjx_fidelity.py`", "2 CPU cores"),
    Claim("mjx_twin_fidelity_gpu_student", "MJX twin scores the `:gpu` student as pymunk does", "`benchmarks/mjx_fidelity.py --checkpoint`", "1× H200"),
    Claim("mjx_twin_speed", "MJX twin: ≥ 1M env steps/s, evaluation ≥ 20× faster", "`benchmarks/bench_mjx_env.py`", "1× H100 / H200"),
    Claim("host_devices_cpu", "Host-env decisions use every CPU core", "`benchmarks/bench_host_devices.py`", "2 CPU cores"),
    Claim("decision_latency_cpu", "Student decides faster than the teacher", "`benchmarks/bench_latency.py`", "2 CPU cores"),
    Claim("decision_latency_h100", "Student decides faster than the teacher", "`benchmarks/bench_latency.py`", "1× H100"),
    Claim("unet_speed_h100", "DP's U-Net in JAX beats DP's PyTorch", "`benchmarks/bench_unet_b1.py`", "1× H100"),
    Claim("pusht_gpu_student_epochs", "The `:gpu` student: 300 epochs against 83", "`pusht_sweep.py:train_steps,gpu`", "1× H200"),
    Claim("multi_model_speed", "K students in one vmapped step: K = 4 ≤ 1.6× one", "`benchmarks/bench_multi_model.py`", "1× H200"),
)
# fmt: on


def _load(path: Path) -> dict[str, Any]:
    return json.loads(path.read_text())


def note_fields(note: Path) -> dict[str, str]:
    """The `- key: value` lines of a folder's NOTE.md (command, commit, machine, date, config, verdict, ...);
    a key given twice keeps both values, joined by "; "."""
    fields: dict[str, str] = {}
    for m in re.finditer(r"^- (\w+): (.+)$", note.read_text(), flags=re.M):
        key, value = m.group(1), m.group(2).strip()
        fields[key] = f"{fields[key]}; {value}" if key in fields else value
    return fields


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


def noise_label(kind: str, bid_means: str = "bid") -> str:
    return bid_means if kind == "bid" else kind


def _at(r: dict[str, Any]) -> tuple[str, float]:
    """Where an evaluation (or a gap) was measured: (noise kind, level)."""
    return r["noise"]["kind"], r["noise"]["level"]


def _rule(selection: dict[str, Any] | None) -> str:
    """A recorded decision rule in words: "farthest of 4 draws", "8 draws by density, d=-0.5"."""
    if not selection:
        return ""
    n, pick = selection["num_candidates"], selection.get("pick", "density")
    if pick == "density":
        return f"{n} draws by density, d={selection['mode_coef']:g}"
    return f"{pick} of {n} draws"


def pipeline_rows(report: dict[str, Any], bid_means: str = "bid") -> list[str]:
    """One row per (policy, noise, context source) of a pipeline report; a student's row also gives its
    gaps to the open-loop and the closed-loop teacher at the same noise, paired over their seeds, where
    the report kept per-episode scores."""
    cfg = report["config"]
    gaps = {
        (g["policy"], g.get("baseline", "teacher"), *_at(g), g["context_source"]): g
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
            how += f", {rule}" if (rule := _rule(r.get("selection"))) else ""
            # the checkpoint evaluated, where the report records it and it is not the last step's
            saved = (r.get("checkpoint") or {}).get("step", steps)
            trained_for = f"{steps} steps" if saved == steps else f"step {saved} of {steps}"
            found = [
                gaps.get((policy, b, *_at(r), r.get("context_source", "-")))
                for b in ("teacher", "teacher_closed")
            ]
            cells = [format_mean_ci(g["gap"], g["gap_ci95"], signed=True) if g else "-" for g in found]
            rows.append(
                f"| {policy} ({model}, {trained_for}{how}) | {noise_label(r['noise']['kind'], bid_means)} "
                f"{r['noise']['level']:g} | {ctx} | {format_mean_ci(r['mean_score'], r['mean_score_ci95'])} | "
                f"{r['success_rate']:.2f} [{lo:.2f}, {hi:.2f}] | {cells[0]} | {cells[1]} | {r['n_episodes']} |"
            )
    return rows


PIPELINE_HEADER = [
    "| policy | env noise | student context | mean score (95% CI) | success [95% CI] | − teacher, paired | − closed-loop teacher, paired | episodes |",
    "|---|---|---|---|---|---|---|---|",
]


def report_summary(report: dict[str, Any], bid_means: str = "bid") -> str:
    """The headline cell of a pipeline report: per env-noise level, the teacher's and the student's mean
    score (commanded context) and their paired gap; the closed-loop teacher's score where evaluated."""
    commanded = lambda r: r.get("context_source", "commanded") == "commanded"
    gaps = {
        _at(g): g
        for g in paired_gaps(report)
        if g["policy"] == "student" and g.get("baseline", "teacher") == "teacher" and commanded(g)
    }
    closed = {_at(r): r for r in report["eval"].get("teacher_closed", [])}
    students = {_at(r): r for r in report["eval"].get("student", []) if commanded(r)}
    parts = []
    for t in report["eval"]["teacher"]:
        key = _at(t)
        where = "static" if key[1] == 0 else f"`{noise_label(key[0], bid_means)}` {key[1]:g}"
        text = f"{where}: teacher {t['mean_score']:.3f}"
        if key in closed:
            text += f", closed-loop teacher {closed[key]['mean_score']:.3f}"
        if key in students:
            text += f", student {students[key]['mean_score']:.3f}"
        if key in gaps:
            text += f" (paired gap {format_mean_ci(gaps[key]['gap'], gaps[key]['gap_ci95'], signed=True)})"
        parts.append(text)
    return "; ".join(parts)


def sweep_table(sweep: dict[str, Any], bid_means: str = "bid") -> list[str]:
    """Markdown rows of a student sweep (`pipeline.sweep`): per value, the teacher rollouts it trained on
    (collection sweeps), its score at each env-noise level and context source with its paired gap to the
    run's teacher and to the run's own student (where the sweep recorded them), and, where it trained
    several seeds, each seed's row and their mean."""
    field = sweep["field"]
    rows = [
        f"| {field} | seed | noise | context | mean score (95% CI) | success | − teacher, paired (95% CI) "
        "| − run's student, paired (95% CI) |",
        "|---|---|---|---|---|---|---|---|",
    ]

    def where(e: dict[str, Any]) -> str:
        return f"{noise_label(e['noise']['kind'], bid_means)} {e['noise']['level']:g} | {e.get('context_source', '-')}"

    for value, r in sweep["runs"].items():
        if "rollouts" in r:
            ro = r["rollouts"]
            rows.append(
                f"| {value} | - | teacher rollouts | - | {ro['mean_score']:.3f} | {ro['success_rate']:.2f} | - | - |"
            )
        per_seed = r.get("seeds") or {str(r.get("seed", "-")): r}
        for seed, s in per_seed.items():
            # the column is the open-loop teacher's gap (the closed-loop one's pairs share their keys)
            gaps = {where(g): g for g in s.get("paired", []) if g.get("baseline", "teacher") == "teacher"}
            own = {where(g): g for g in s.get("minus_run_student", [])}
            for e in s["eval"]:
                rows.append(
                    f"| {value} | {seed} | {where(e)} | {format_mean_ci(e['mean_score'], e['mean_score_ci95'])} | "
                    f"{e['success_rate']:.2f} | {_sweep_gap(gaps.get(where(e)))} | {_sweep_gap(own.get(where(e)))} |"
                )
        for m in r.get("seed_mean", []):
            spread = f"{min(m['seed_scores']):.3f}–{max(m['seed_scores']):.3f}"
            gap = f"{m['gap']:+.3f}" if "gap" in m else "-"
            rows.append(
                f"| {value} | mean of {len(m['seed_scores'])} | {where(m)} | {m['mean_score']:.3f} "
                f"(seeds {spread}) | - | {gap} | - |"
            )
    return rows


def _physics(path: Path) -> str:
    """The twin physics a file measured, from its name: `mjx_fidelity_fast.json` → "fast"."""
    return path.stem.split("_")[-1]


def fidelity_lines(path: Path, fid: dict[str, Any]) -> list[str]:
    """One-step and open-loop pose errors and the closed-loop score gap of `mjx_fidelity.py`."""
    kp, step = fid["open_loop"]["summary"]["keypoint"], fid["one_step"]
    out = [
        f"`{path.name}` (twin physics `{_physics(path)}`, {fid['device']}): one control step from pymunk's states "
        f"errs {step['keypoint_error_mean_px']:.3f} px (p90 {step['keypoint_error_p90_px']:.3f}) in keypoints; "
        f"replayed open loop over {len(fid['open_loop']['seeds'])} expert episodes, {kp['mean_at_10']:.2f} / "
        f"{kp['mean_at_100']:.2f} / {kp['mean_at_300']:.2f} px at steps 10 / 100 / 300."
    ]
    if c := fid.get("closed_loop"):
        pm, mj = c["pymunk"], c["mjx"]
        out[0] += (
            f" Closed loop on {pm['n_episodes']} test seeds: pymunk "
            f"{format_mean_ci(pm['mean_score'], pm['mean_score_ci95'])}, twin "
            f"{format_mean_ci(mj['mean_score'], mj['mean_score_ci95'])}; gap {c['score_gap']:+.3f}, "
            f"per-seed correlation {c['per_seed_score_correlation']:.3f}."
        )
    return [*out, ""]


def fidelity_summary(files: list[tuple[Path, dict[str, Any]]]) -> str:
    parts = []
    for path, fid in files:
        c = fid["closed_loop"]
        part = (
            f"`{_physics(path)}` physics: pymunk {c['pymunk']['mean_score']:.3f}, twin {c['mjx']['mean_score']:.3f} "
            f"(gap {c['score_gap']:+.3f}, per-seed r {c['per_seed_score_correlation']:.2f})"
        )
        if "episodes_per_s_warm" in c["mjx"]:
            part += (
                f"; {c['mjx']['episodes_per_s_warm']:.1f} episodes/s on the twin against "
                f"{c['pymunk']['episodes_per_s_warm']:.1f} on pymunk ({c.get('workers', 0)} processes), compiled"
            )
        parts.append(part)
    return f"{files[0][1]['closed_loop']['pymunk']['n_episodes']} test seeds; " + "; ".join(parts)


def _physics_rows(bench: dict[str, Any]) -> dict[str, list[dict[str, Any]]]:
    """The twin's throughput rows by physics name ("default" the twin's own)."""
    return bench.get("mjx_physics_variants") or {"default": bench["mjx"]}


def _in_workers(e: dict[str, Any]) -> str:
    n = e.get("pymunk_workers", 0)
    return f" (in {n} processes)" if n else ""


def mjx_bench_lines(path: Path, bench: dict[str, Any]) -> list[str]:
    """The MJX-vs-pymunk throughput table and the evaluation wall times of `bench_mjx_env.py`."""
    out = [
        f"`{path.name}`, {bench['device_kind']}, {bench['cpu_count']} CPU cores, jax {bench['jax']}: "
        "control steps per second (each the env's physics substeps).",
        "",
        "| env | B | steps/s | compile s |",
        "|---|---|---|---|",
    ]
    for name, rows in _physics_rows(bench).items():
        out += [
            f"| MJX twin, `{name}` physics | {r['batch']} | {r['steps_per_s']:,.0f} | {r['compile_s']:.1f} |"
            for r in rows
        ]
    for r in bench.get("pymunk", {}).values():
        out.append(
            f"| pymunk, {r['workers']} process(es) | {r['batch_per_worker'] * r['workers']} | {r['steps_per_s']:,.0f} | - |"
        )
    for e in bench.get("eval", []):
        pymunk_s = e["pymunk_second_call"]["wall_s"]
        out += [
            "",
            f"Evaluation of the {e['policy']}, {e['episodes']} episodes × 300 steps, twin physics "
            f"`{e.get('mjx_physics', 'default')}`: pymunk {pymunk_s:.1f} s{_in_workers(e)}, twin {e['mjx_first_call']['wall_s']:.1f} s "
            f"(first call, with compilation) / {e['mjx_second_call']['wall_s']:.1f} s (second call): "
            f"{pymunk_s / e['mjx_second_call']['wall_s']:.1f}× faster.",
        ]
    return [*out, ""]


def _short_device(bench: dict[str, Any]) -> str:
    return bench.get("device_kind", "?").replace("NVIDIA ", "").split(" ")[0]


def mjx_speed_summary(benches: list[dict[str, Any]]) -> str:
    """The twin's steps/s at the largest batch measured, per physics and device, and each evaluation's
    speed-up with the policy it timed."""
    rows = [(name, r, b) for b in benches for name, rs in _physics_rows(b).items() for r in rs]
    top = max(r["batch"] for _, r, _ in rows)
    parts = [
        f"B={top}: "
        + ", ".join(
            f"{r['steps_per_s']:,.0f} steps/s `{name}` ({_short_device(b)})"
            for name, r, b in rows
            if r["batch"] == top
        )
    ]
    evals = [(e, b) for b in benches for e in b.get("eval", [])]
    if evals:
        speedups = ", ".join(
            f"{e['pymunk_second_call']['wall_s'] / e['mjx_second_call']['wall_s']:.1f}× `{e.get('mjx_physics', 'default')}`"
            f" ({e.get('policy', 'policy').split(' (')[0]}, {_short_device(b)})"
            for e, b in evals
        )
        parts.append(f"{evals[0][0]['episodes']}-episode evaluation vs pymunk: {speedups}")
    return "; ".join(parts)


def _student_rule(lat: dict[str, Any]) -> tuple[str, float]:
    """The benchmarked student's own decision rule in words and its ms per decision."""
    r = lat["student_rule"]
    draws = f"{r['sampler']['method'].upper()}-{r['sampler']['num_steps']}"
    sel = r.get("selection")
    words = f"{sel['pick']} of {sel['num_candidates']} {draws} draws" if sel else f"one {draws} draw"
    return words, r["ms"]


def latency_lines(path: Path, lat: dict[str, Any]) -> list[str]:
    s, t = lat["student"]["ms"], lat["teacher"]
    rule, ms = _student_rule(lat)
    return [
        f"`{path.name}`, {lat['device_kind']}, jax {lat['jax_version']}, the `{lat['variant']}` variant's models: "
        f"student ({lat['student']['model']['kind']}, c={lat['student']['context']}, predicts "
        f"{lat['student']['predicted_horizon']}, executes {lat['student']['executed']}) {s['1']:.2f} / {s['3']:.2f} / "
        f"{s['100']:.2f} ms per decision at k = 1 / 3 / 100 DDIM steps, {ms:.2f} ms with its rule ({rule}); "
        f"teacher (N={t['num_candidates']} × {t['steps']} {t['sampler'].upper()} steps + selection) "
        f"{t['ms_per_chunk']:.1f} ms per chunk = {t['ms_per_env_step']:.2f} ms per env step.",
        "",
    ]


HOST_CASES = {
    "teacher_closed_loop_50": "teacher, 50 envs (closed-loop evaluation)",
    "teacher_open_loop_100": "teacher, 100 envs (open-loop evaluation)",
    "student_100": "student, 100 envs",
    "teacher_collection_50": "teacher's 16 candidates, 50 envs (collection)",
}


def host_devices_summary(bench: dict[str, Any]) -> str:
    """Each decision case's ms on one CPU device and split over the cores, and the train step's."""
    parts = [
        f"{HOST_CASES[name]}: {c['ms']['one_device']:.0f} → {c['ms']['cores']:.0f} ms ({c['speedup']:.2f}×)"
        for name, c in bench["cases"].items()
        if name in HOST_CASES
    ]
    t = bench["cases"]["teacher_train_step"]
    parts.append(
        f"train step, data-parallel (not used): {t['ms_per_step']['one_device']:.0f} → "
        f"{t['ms_per_step']['cores']:.0f} ms ({t['speedup']:.2f}×)"
    )
    return f"{bench['cpu_devices']} devices: " + "; ".join(parts)


def host_devices_lines(path: Path, bench: dict[str, Any]) -> list[str]:
    rows = [
        f"| {HOST_CASES[name]} | {c['devices']} | {c['ms']['one_device']:.1f} | {c['ms']['cores']:.1f} "
        f"| {c['speedup']:.2f}× | {c['action_max_diff_px']:.2g} px |"
        for name, c in bench["cases"].items()
        if name in HOST_CASES
    ]
    return [
        f"`{path.name}`, {bench['cpu']}, {bench['usable_cores']} cores, jax {bench['jax_version']}, median of "
        f"{bench['iters']} alternating calls:",
        "",
        "| decision | split over | one device, ms | split, ms | speed-up | largest action difference |",
        "|---|---|---|---|---|---|",
        *rows,
        "",
    ]


def latency_summary(files: list[tuple[Path, dict[str, Any]]]) -> str:
    parts = []
    for _, lat in files:
        rule, ms = _student_rule(lat)
        t = lat["teacher"]
        parts.append(
            f"`{lat['variant']}` models: student ({rule}) {ms:.2f} ms per step, teacher {t['ms_per_chunk']:.1f} ms "
            f"per chunk ({t['ms_per_env_step']:.2f} ms per step)"
        )
    return "; ".join(parts)


def _b1_samples(files: list[dict[str, Any]]) -> list[float]:
    """Batch-1 100-step sample times of the U-Net with its stride-2 convs as matmuls (the configs')."""
    return [r["ms"] for b in files for r in b["results"] if r["resample_impl"] == "matmul"]


def _train_steps(files: list[dict[str, Any]]) -> list[tuple[int, float]]:
    """(steps fused per call, median ms per step) of `profile_unet.py --only scan` files."""
    return [(int(k[4:]), v["median"]) for p in files for k, v in p["ms"].items() if k.startswith("scan")]


def unet_lines(b1: list[tuple[Path, dict[str, Any]]], prof: list[tuple[Path, dict[str, Any]]]) -> list[str]:
    out = []
    for path, p in prof:
        for n, ms in _train_steps([p]):
            out.append(
                f"`{path.name}`, {p['device_kind']}, jax {p['jax_version']}: train step of DP's U-Net, batch "
                f"{p['train_batch']}, {p['dtype']}, {n} steps fused per call, stride-2 convs `{p['resample_impl']}`: "
                f"{ms:.3f} ms per step (DP's PyTorch: {DP_TORCH_MS['train']:g} ms)."
            )
    for path, b in b1:
        samples = ", ".join(
            f"`{r['resample_impl']}` stride-2 convs {r['ms']:.2f} ms ({r['floor_ratio']:.1f}× the bandwidth floor)"
            for r in b["results"]
        )
        out.append(
            f"`{path.name}`, {b['device_kind']}, jax {b['jax_version']}: batch-1 100-step DDPM sample, {b['dtype']}: "
            f"{samples} (DP's PyTorch: {DP_TORCH_MS['1']:g} ms)."
        )
    return [x for line in out for x in (line, "")]


def unet_summary(b1: list[dict[str, Any]], prof: list[dict[str, Any]]) -> str:
    parts = [f"train step {ms:.2f} ms ({n} fused per call; DP 23 ms)" for n, ms in _train_steps(prof)]
    if samples := _b1_samples(b1):
        parts.append(f"batch-1 100-step sample {min(samples):.2f}–{max(samples):.2f} ms (DP 470 ms)")
    return "; ".join(parts)


def sweep_summary(sweep: dict[str, Any]) -> str:
    """A sweep's headline cell: per value, its student's score at each env noise (commanded context) with
    its paired gaps to the run's teacher and to the run's own student."""
    parts = []
    for value, r in sweep["runs"].items():
        gaps = {(g["noise"]["level"], g["context_source"]): g for g in r.get("paired", [])
                if g.get("baseline", "teacher") == "teacher"}  # fmt: skip
        own = {(g["noise"]["level"], g["context_source"]): g for g in r.get("minus_run_student", [])}
        for e in r["eval"]:
            if e.get("context_source", "commanded") != "commanded":
                continue
            k = (e["noise"]["level"], e.get("context_source", "-"))
            text = f"{sweep['field']}={value}, noise {e['noise']['level']:g}: student {e['mean_score']:.3f}"
            text += f" (− teacher {_sweep_gap(gaps.get(k))}; − run's student {_sweep_gap(own.get(k))})"
            parts.append(text)
    return "; ".join(parts)


def _sweep_gap(g: dict[str, Any] | None) -> str:
    return "-" if g is None else format_mean_ci(g["gap"], g["gap_ci95"], signed=True)


def multi_model_summary(benches: list[dict[str, Any]]) -> str:
    """K vmapped models' time per call against one model's and K separate models', per K measured."""
    parts = []
    for b in benches:
        one = next((r for r in b["results"] if r["K"] == 1), None)
        for r in b["results"]:
            if r["K"] == 1 or one is None:
                continue
            parts.append(
                f"K={r['K']}: {r['multi_ms_per_call']:.1f} ms per {b['steps_per_call']} steps, "
                f"{r['multi_ms_per_call'] / one['multi_ms_per_call']:.2f}× one model "
                f"({one['multi_ms_per_call']:.1f} ms), {r['speedup']:.2f}× faster than {r['K']} separate "
                f"({_short_device(b)})"
            )
    return "; ".join(parts)


def multi_model_lines(path: Path, bench: dict[str, Any]) -> list[str]:
    """Every K of `bench_multi_model.py`: both ways' ms per call and the speed-up."""
    out = [
        f"`{path.name}` ({bench['device_kind']}, jax {bench['jax_version']}, {bench['num_params']:,} parameters, "
        f"batch {bench['batch_size']}, {bench['steps_per_call']} steps per call, median of {bench['iters']}):",
        "",
        "| K | vmapped ms | separate ms | speed-up |",
        "|---|---|---|---|",
    ]
    out += [
        f"| {r['K']} | {r['multi_ms_per_call']:.1f} | {r['separate_ms_per_call']:.1f} | {r['speedup']:.2f}× |"
        for r in bench["results"]
    ]
    return [*out, ""]


def ranking_summary(rank: dict[str, Any]) -> str:
    """The headline cell of `validation_ranking.py`: rank agreement, both picks and their paired gap."""
    full = dict(zip(rank["steps"], (p["full"] for p in rank["points"])))
    gap = rank["pick_gap"]
    return (
        f"{len(rank['points'])} validation points of the {rank['stage']}: Spearman {rank['spearman']:.2f} between "
        f"{rank['cheap_episodes']}- and {rank['full_episodes']}-episode scores; the cheap pick (step "
        f"{rank['cheap_pick_step']}) scores {full[rank['cheap_pick_step']]:.3f} in full, the full pick (step "
        f"{rank['full_pick_step']}) {full[rank['full_pick_step']]:.3f}; paired gap {gap['mean']:+.3f} "
        f"[{gap['ci95'][0]:+.3f}, {gap['ci95'][1]:+.3f}]"
    )


def ranking_lines(path: Path, rank: dict[str, Any]) -> list[str]:
    """Both validations' scores at every validation point of `validation_ranking.py`."""
    out = [
        f"`{path.name}` ({rank['device']}): the {rank['stage']} of `{rank['run']}` retrained, validation seeds "
        f"from {rank['val_seed_start']}.",
        "",
        f"| step | {rank['cheap_episodes']} episodes | {rank['full_episodes']} episodes |",
        "|---|---|---|",
    ]
    out += [f"| {s} | {p['cheap']:.3f} | {p['full']:.3f} |" for s, p in zip(rank["steps"], rank["points"])]
    return [*out, ""]


def wall_lines(path: Path, walls: dict[str, Any]) -> list[str]:
    """The twin's wall models on pymunk replays that reach the walls (`mjx_fidelity.py --walls`)."""
    names = list(walls["variants"])
    out = [
        f"`{path.name}` ({walls['device']}): the twins {', '.join(f'`{n}`' for n in names)} on pymunk replays. "
        "Keypoint error in px, one step from pymunk's state over the steps where the block moved (median / p90), "
        "and replayed open loop (mean at steps 10 / 50 / 100).",
        "",
        "| replays | twin | one step, contact | one step, wall contact | one step, across a wall | open loop |",
        "|---|---|---|---|---|---|",
    ]
    for kind, row in walls["kinds"].items():
        for n in names:
            one = row[n]["one_step_keypoint_px"]
            q = lambda x: f"{x['median']:.2f} / {x['p90']:.2f} (n {x['n']})" if x["n"] else "-"
            open_loop = " / ".join(f"{v['mean']:.2f}" for v in row[n]["open_loop_keypoint_px"].values())
            out.append(
                f"| {kind}, {row['episodes']} × {row['steps']} | `{n}` | {q(one['contact'])} | "
                f"{q(one['wall_contact'])} | {q(one['across_wall'])} | {open_loop} |"
            )
    return [*out, ""]


def _files(folder: Path, pattern: str) -> list[tuple[Path, dict[str, Any]]]:
    return [(p, _load(p)) for p in sorted(folder.glob(pattern))]


def folder_summary(folder: Path, claim: Claim) -> str:
    """The headline cell of a measured folder, from its JSON files (the first kind found)."""
    if (folder / "report.json").exists():
        return report_summary(_load(folder / "report.json"), claim.bid_means)
    if fid := _files(folder, "mjx_fidelity*.json"):
        return fidelity_summary(fid)
    if bench := _files(folder, "bench_mjx_env*.json"):
        return mjx_speed_summary([b for _, b in bench])
    if lat := _files(folder, "bench_latency*.json"):
        return latency_summary(lat)
    if host := _files(folder, "bench_host_devices*.json"):
        return host_devices_summary(host[0][1])
    if rank := _files(folder, "validation_ranking*.json"):
        return ranking_summary(rank[0][1])
    if multi := _files(folder, "bench_multi_model*.json"):
        return multi_model_summary([b for _, b in multi])
    if sweeps := _files(folder, "*sweep*.json"):
        return sweep_summary(sweeps[0][1])
    b1, prof = _files(folder, "bench_unet_b1*.json"), _files(folder, "profile_unet*.json")
    if b1 or prof:
        return unet_summary([b for _, b in b1], [p for _, p in prof])
    if (folder / "figure.json").exists():
        return figure_summary(_load(folder / "figure.json"), folder.name)
    if (folder / "figure.png").exists():
        return f"[figure.png]({FIGURE.format(folder.name)})"
    raise ValueError(
        f"{folder}: no result file the table knows (report.json, mjx_fidelity*, bench_*, validation_ranking*, "
        "*sweep*.json, figure.png)"
    )


def _gap(g: dict[str, Any] | None) -> str:
    return "-" if g is None else format_mean_ci(g["mean"], g["ci95"], signed=True)


def figure_summary(fig: dict[str, Any], name: str) -> str:
    """A figure's headline cell: its pre-registered verdicts' paired gaps, its seeds and test episodes
    (a merged figure's: per task, and the tasks not run yet)."""
    if "tasks" in fig:
        parts = [f"{t}: {_verdict_gaps(p['verdicts']) or 'no verdict'}" for t, p in fig["tasks"].items()]
        missing = [f"not yet run: {', '.join(fig['missing'])}"] if fig.get("missing") else []
        return "; ".join([*parts, *missing, f"[figure.png]({FIGURE.format(name)})"])
    n = max((r["n_episodes"] for r in fig["rows"]), default=0)
    seeds = f"{len(fig['teacher_seeds'])} teacher × {len(fig['student_seeds'])} student seeds, ≤ {n} episodes"
    if sweep_values(fig) is not None:  # the curve, not the pipeline's student alone
        gaps = [_sweep_curve(fig)]
    else:
        gaps = [g] if (g := _verdict_gaps(fig.get("verdicts", {}))) else []
    return "; ".join([*gaps, seeds, f"[figure.png]({FIGURE.format(name)})"])


def _sweep_curve(fig: dict[str, Any]) -> str:
    """A sweep figure's student scores per swept value, static and under each noise (commanded
    context), e.g. `policy.context_noise 0: 0.935 / 0.916, 0.1: ...` (static / bid 1)."""
    field, curves, _ = curve_series(fig)
    envs = sorted((e for e in curves if not e.endswith("context")), key=lambda e: e != "static")
    xs = sorted({x for e in envs for x, _, _ in curves[e]})
    at = {(e, x): m for e in envs for x, m, _ in curves[e]}
    values = [f"{x:g}: " + " / ".join(f"{at[(e, x)]:.3f}" if (e, x) in at else "-" for e in envs) for x in xs]
    return f"student by {field}, {' / '.join(envs)}: " + ", ".join(values)


def _verdict_gaps(v: dict[str, Any]) -> str:
    """The paired gaps of a figure's static-match and stochastic-win verdicts."""
    parts = []
    if "static_match" in v:
        parts.append(f"static: student − teacher {_gap(v['static_match']['minus_teacher'])}")
    if "stochastic_win" in v:
        w = v["stochastic_win"]
        parts.append(
            f"bid 1: {_gap(w['minus_teacher'])} (vs closed loop {_gap(w.get('minus_teacher_closed'))})"
        )
    return "; ".join(parts)


FIGURE_HEADER = [
    "| setting | policy | noise | context | mean score (95% CI) | success [95% CI] | n | − teacher | − teacher (closed) |",
    "|---|---|---|---|---|---|---|---|---|",
]


def figure_lines(path: Path, fig: dict[str, Any]) -> list[str]:
    """A figure's rows as a table: every cell pooled over its seeds, students with both paired gaps."""
    out = [f"`{path.name}` ({fig['device']}, commit `{fig['commit']}`):", "", *FIGURE_HEADER]
    for r in fig["rows"]:
        setting = ", ".join(f"{k}={v}" for k, v in r["setting"].items()) or "-"
        lo, hi = r["success_ci95"]
        out.append(
            f"| {setting} | {r['policy']} | {r['noise']['kind']} {r['noise']['level']:g} | {r['context_source']} "
            f"| {format_mean_ci(r['mean'], r['ci95'])} | {r['success']:.2f} [{lo:.2f}, {hi:.2f}] "
            f"| {r['n_episodes']} | {_gap(r.get('minus_teacher'))} | {_gap(r.get('minus_teacher_closed'))} |"
        )
    return [*out, ""]


def folder_details(folder: Path, claim: Claim) -> list[str]:
    """The results page's tables and lines for a measured folder, every JSON file it holds."""
    out: list[str] = []
    if (folder / "report.json").exists():
        report = _load(folder / "report.json")
        out += [*PIPELINE_HEADER, *pipeline_rows(report, claim.bid_means), ""]
    for path, sweep in _files(folder, "*sweep*.json"):
        out += [
            f"Student sweep over `{sweep['field']}` (`{path.name}`):",
            "",
            *sweep_table(sweep, claim.bid_means),
            "",
        ]
    for path, fig in _files(folder, "figure.json"):
        out += figure_lines(path, fig)
    for path, fid in _files(folder, "mjx_fidelity*.json"):
        out += fidelity_lines(path, fid)
    for path, walls in _files(folder, "mjx_walls*.json"):
        out += wall_lines(path, walls)
    for path, rank in _files(folder, "validation_ranking*.json"):
        out += ranking_lines(path, rank)
    for path, bench in _files(folder, "bench_mjx_env*.json"):
        out += mjx_bench_lines(path, bench)
    for path, lat in _files(folder, "bench_latency*.json"):
        out += latency_lines(path, lat)
    for path, bench in _files(folder, "bench_multi_model*.json"):
        out += multi_model_lines(path, bench)
    for path, bench in _files(folder, "bench_host_devices*.json"):
        out += host_devices_lines(path, bench)
    out += unet_lines(_files(folder, "bench_unet_b1*.json"), _files(folder, "profile_unet*.json"))
    # plots, linked relative to docs/
    out += [f"![{p.name}](../results/{claim.folder}/{p.name})" for p in sorted(folder.glob("*.png"))]
    return out


def render_headline(results_dir: str | Path, claims: tuple[Claim, ...] = CLAIMS) -> str:
    """The README's headline table: one row per claim, its numbers read from the folder's files and its
    verdict from the folder's NOTE.md; a claim whose folder does not exist yet says so."""
    results_dir = Path(results_dir)
    rows = ["| claim | config | hardware | result | verdict | folder |", "|---|---|---|---|---|---|"]
    for c in claims:
        folder = results_dir / c.folder
        if folder.exists():
            result, verdict = folder_summary(folder, c), note_fields(folder / "NOTE.md")["verdict"]
        else:
            result, verdict = NOT_RUN, NOT_TESTED
        rows.append(
            f"| {c.claim} | {c.config} | {c.hardware} | {result} | {verdict} | `results/{c.folder}/` |"
        )
    return "\n".join(rows) + "\n"


def render(results_dir: str | Path, claims: tuple[Claim, ...] = CLAIMS) -> str:
    """The results page: per claim, its folder's NOTE.md and every number of its JSON files."""
    results_dir = Path(results_dir)
    out: list[str] = []
    for c in claims:
        folder = results_dir / c.folder
        if not folder.exists():
            out += [f"## {c.claim}", "", f"{NOT_RUN.capitalize()}: `results/{c.folder}/`, {c.config}.", ""]
            continue
        out += [
            nest_headings((folder / "NOTE.md").read_text().strip(), 1),
            "",
            *folder_details(folder, c),
            "",
        ]
    return re.sub(r"\n{3,}", "\n\n", "\n".join(out)).rstrip() + "\n"


def _replace_block(doc: str | Path, start: str, end: str, body: str) -> str:
    doc = Path(doc)
    text = doc.read_text()
    if start not in text or end not in text:
        raise ValueError(f"{doc} lacks the {start} ... {end} markers")
    doc.write_text(
        re.sub(re.escape(start) + ".*?" + re.escape(end), lambda _: f"{start}\n{body}{end}", text, flags=re.S)
    )
    return body


def update_results_doc(doc: str | Path, results_dir: str | Path, claims: tuple[Claim, ...] = CLAIMS) -> str:
    """Replaces the text between the results markers of `doc` (docs/results.md) with `render(results_dir)`."""
    return _replace_block(doc, START, END, render(results_dir, claims))


def update_headline(readme: str | Path, results_dir: str | Path, claims: tuple[Claim, ...] = CLAIMS) -> str:
    """Replaces the text between the headline markers of `readme` with `render_headline(results_dir)`."""
    return _replace_block(readme, HEADLINE_START, HEADLINE_END, render_headline(results_dir, claims))
