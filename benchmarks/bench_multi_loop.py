"""The training loops end to end: K student runs as one vmapped state (`train_and_evaluate_many`) against
one run alone (`train_and_evaluate`), and K models' validation in one unroll against K validations, in
one process.

`bench_multi_model.py` times the compiled step only. This times what a sweep or figure pays per call of
it: the step plus the loop's host work (metrics to the host, the NaN guard, the metric writers, taking
each model's state out of the stack when it validates or checkpoints). Validation is off and the only
checkpoint is the last, so a loop's ms per call minus the step's is its overhead.

The runs are Push-T's `:gpu` student (DP U-Net, bf16, batch 256, 100 steps a call; `--tiny`: the `:cpu`
student's 1/8-width U-Net, batch 32, 2 steps a call), trained on a few scripted-expert demos written to a
temporary folder. The JSON records the device and, per K, the median ms per call from each run's metrics
log (the first call, which compiles, and the last, which checkpoints, left out), per model-step, and
against one run alone; and the seconds of K validations of the student's size (`:gpu`: 20 episodes, as
the sweeps validate) one after another and as one unroll (`ClosedLoopValidator.many`), for K untrained
models (they never finish early, so every episode runs the task's full length, as early in training).

Usage:
  python benchmarks/bench_multi_loop.py --ks 1,2,4 --out bench_multi_loop.json            # GPU
  python benchmarks/bench_multi_loop.py --ks 1,2,4 --calls 10 --no-validation  # GPU, ~5 min: loops only
  python benchmarks/bench_multi_loop.py --tiny --out /tmp/bench_multi_loop_tiny.json      # CPU check
"""

import argparse
import itertools
import json
import statistics
import tempfile
import time
from pathlib import Path

import jax
import ml_collections
from bench_denoisers import run_header

from experiments.configs import pusht_s2l
from s2l_jax.pipeline.demos import collect_expert_demos
from s2l_jax.pipeline.validation import make_validator
from s2l_jax.train.loop import prepare_run, train_and_evaluate
from s2l_jax.train.multi import stack_states
from s2l_jax.train.multi_loop import train_and_evaluate_many


def student_config(tiny: bool, demos: str, calls: int, steps_per_call: int) -> ml_collections.ConfigDict:
    """The `:gpu` (or, tiny, `:cpu`) student on `demos`, `calls` calls long, without validation."""
    c = pusht_s2l.get_config("cpu" if tiny else "gpu").student
    t = c.train
    t.steps_per_call = steps_per_call or (2 if tiny else 100)
    t.num_epochs, t.num_steps = 0, calls * t.steps_per_call
    t.ckpt_every = t.eval_every = t.num_steps
    if tiny:
        t.batch_size = 32
    c.data.path, c.eval.val_episodes = demos, 0
    return c


def ms_per_call(workdir: Path) -> list[float]:
    """Wall ms between consecutive metric records of a run: one per call of its step after the first."""
    times = [json.loads(line)["time"] for line in open(workdir / "metrics.jsonl")]
    return [1e3 * (b - a) for a, b in itertools.pairwise(times)]


def validation_seconds(configs: list[ml_collections.ConfigDict], root: Path) -> dict[str, float]:
    """Seconds of the K configs' validations one after another and as one unroll (each timed once more
    after a first, compiling, call)."""
    runs = [prepare_run(c, root / str(k)) for k, c in enumerate(configs)]
    validate = make_validator(configs[0])
    keys = jax.random.split(jax.random.key(0), len(runs))
    params_K = stack_states([r.state for r in runs]).params

    def timed(call) -> float:
        call()
        t = time.perf_counter()
        call()
        return time.perf_counter() - t

    out = {
        "val_episodes": len(validate.seeds),
        "val_alone_s": timed(lambda: [validate(r.policy, r.state.params, k) for r, k in zip(runs, keys)]),
    }
    if len(runs) > 1:
        out["val_together_s"] = timed(lambda: validate.many([r.policy for r in runs], params_K, keys))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--ks", default="1,2,4", help="model counts K of the vmapped loop")
    parser.add_argument("--calls", type=int, default=0, help="calls of the step per run (0: 30; 8 tiny)")
    parser.add_argument("--steps-per-call", type=int, default=0, help="0: the config's (2 with --tiny)")
    parser.add_argument("--val-episodes", type=int, default=0, help="0: the config's (2 with --tiny)")
    parser.add_argument("--tiny", action="store_true", help="the :cpu student, few calls (CPU check)")
    parser.add_argument("--no-validation", action="store_true", help="time the training loops only")
    parser.add_argument("--out", default="bench_multi_loop.json")
    args = parser.parse_args()
    ks = [int(k) for k in args.ks.split(",")]
    calls = args.calls or (8 if args.tiny else 30)

    with tempfile.TemporaryDirectory() as tmp:
        root = Path(tmp)
        demos = pusht_s2l.get_config("smoke").demos
        demos.num_episodes, demos.workers = 4, 2
        collect_expert_demos(demos, root / "demos")
        base = student_config(args.tiny, str(root / "demos/demos.zarr"), calls, args.steps_per_call)
        val_episodes = args.val_episodes or (2 if args.tiny else 20)  # the sweeps validate on 20
        report: dict = {
            **run_header(args.tiny),
            "device": str(jax.devices()[0]),
            "model": base.model.to_dict(),
            "batch_size": int(base.train.batch_size),
            "steps_per_call": int(base.train.steps_per_call),
            "calls": calls,
            "results": [],
        }
        alone = train_and_evaluate(base, root / "alone")
        alone_ms = statistics.median(ms_per_call(root / "alone")[:-1])
        report["alone_ms_per_call"] = alone_ms
        report["alone_train_seconds"] = alone["train_seconds_this_call"]
        for k in ks:
            configs = [ml_collections.ConfigDict(base.to_dict()) for _ in range(k)]
            for s, c in enumerate(configs):
                c.train.seed = s
            workdirs = [root / f"K{k}" / f"seed{s}" for s in range(k)]
            train_and_evaluate_many(configs, workdirs, log=lambda *_: None)
            ms = statistics.median(ms_per_call(workdirs[0])[:-1])
            report["results"].append(
                {
                    "K": k,
                    "ms_per_call": ms,
                    "ms_per_model_step": ms / (k * base.train.steps_per_call),
                    "vs_alone": ms / alone_ms,
                    "ms_all": [round(t, 2) for t in ms_per_call(workdirs[0])],
                }
            )
            if not args.no_validation:
                for c in configs:
                    c.eval.val_episodes = val_episodes
                report["results"][-1].update(validation_seconds(configs, root / f"val{k}"))
            Path(args.out).write_text(json.dumps(report, indent=2))

    print(f"{report['device_kind']}: batch {report['batch_size']}, {report['steps_per_call']} steps per call")
    print(f"one run alone: {alone_ms:.1f} ms per call")
    print(
        f"{'K':>3} {'ms per call':>12} {'x alone':>8} {'ms per model-step':>18} {'K validations s (apart / together)':>36}"
    )
    for r in report["results"]:
        val = "-"
        if "val_alone_s" in r:
            val = f"{r['val_alone_s']:.1f} / {r.get('val_together_s', r['val_alone_s']):.1f}"
        print(
            f"{r['K']:>3} {r['ms_per_call']:>12.1f} {r['vs_alone']:>8.2f} {r['ms_per_model_step']:>18.3f} {val:>36}"
        )
    print(f"wrote {args.out}")


if __name__ == "__main__":
    main()
