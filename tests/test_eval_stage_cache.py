"""The pipeline's evaluation cache: a result is reused only if it was sampled and picked the same way, of a
policy made from the same inputs, on as many episodes."""

import json
import types

import ml_collections
import numpy as np

import s2l_jax.distill.pipeline as pipeline
from s2l_jax.eval.run import selection_info


def test_cached_result_is_reused_only_for_the_same_sampler_and_pick(tmp_path, monkeypatch):
    ckpt = tmp_path / "student" / "ckpt"
    ckpt.mkdir(parents=True)
    (ckpt / "policy.json").write_text(json.dumps({"config": {"train": {"lr": 1e-4}}}))
    data = {"data": {"collect": {"mode_coef": 0.5}}}
    (ckpt.parent / "inputs.json").write_text(json.dumps(data))
    spec = types.SimpleNamespace(context=0, sampler="ddim", num_inference_steps=3)
    monkeypatch.setattr(
        pipeline, "restore_policy", lambda ckpt: (types.SimpleNamespace(spec=spec), None, None, None)
    )
    calls = []

    def fake_evaluate(policy, params, task, n, noise, **kw):
        calls.append(kw["num_candidates"])
        return {
            "mean_score": 0.1 * len(calls),
            "mean_score_ci95": 0.0,
            "success_rate": 0.0,
            "noise": {"kind": noise.kind, "level": noise.level},
            "context_source": kw["context_source"],
            **(
                {"selection": selection_info(kw["num_candidates"], kw["mode_coef"])}
                if kw["num_candidates"]
                else {}
            ),
        }

    monkeypatch.setattr(pipeline, "evaluate_policy", fake_evaluate)
    ev = ml_collections.ConfigDict({"noise_levels": (0.0,), "noise_kind": "bid", "num_episodes": 2})
    logged = []
    run = lambda **kw: pipeline._eval_stage(
        "student", ckpt, ev, "pusht", tmp_path / "eval", logged.append, **kw
    )
    first = run()
    assert calls == [0] and "selection" not in first[0]
    assert np.isclose(run()[0]["mean_score"], 0.1) and calls == [0]  # same settings: cached
    picked = run(num_candidates=16, mode_coef=-0.5)  # another pick: evaluated again, cache replaced
    assert calls == [0, 16] and np.isclose(picked[0]["mean_score"], 0.2)
    stored = json.loads((tmp_path / "eval" / "student_bid0_commanded.json").read_text())
    assert stored["selection"] == {"num_candidates": 16, "mode_coef": -0.5}
    run(num_candidates=16, mode_coef=-0.5)
    assert calls == [0, 16]
    run(num_candidates=16, mode_coef=-0.5, method="ddim", num_steps=10)  # another sampler
    assert calls == [0, 16, 16]
    assert "inputs" not in run(num_candidates=16, mode_coef=-0.5, method="ddim", num_steps=10)[0]
    assert calls == [0, 16, 16]  # the returned result leaves the inputs to its file
    # another episode count, another policy (its recorded config or its data), a record without inputs:
    # each is evaluated again, the log naming what changed
    again = lambda: run(num_candidates=16, mode_coef=-0.5, method="ddim", num_steps=10)
    ev.num_episodes = 3
    again()
    assert calls == [0, 16, 16, 16] and "cached with other num_episodes" in logged[-2]
    (ckpt / "policy.json").write_text(json.dumps({"config": {"train": {"lr": 3e-4}}}))
    again()
    assert len(calls) == 5 and "cached with other policy.config.train.lr" in logged[-2]
    data["data"]["collect"]["mode_coef"] = 1.0
    (ckpt.parent / "inputs.json").write_text(json.dumps(data))
    again()
    assert len(calls) == 6 and "policy.inputs.data.collect.mode_coef" in logged[-2]
    again()
    assert len(calls) == 6  # unchanged since: cached
    path = tmp_path / "eval" / "student_bid0_commanded.json"
    path.write_text(json.dumps({k: v for k, v in json.loads(path.read_text()).items() if k != "inputs"}))
    again()
    assert len(calls) == 7 and "without a record of its policy and env" in logged[-2]
