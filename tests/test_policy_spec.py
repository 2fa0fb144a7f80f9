"""A policy config is read strictly: a misspelled field is an error, not a silent default."""

import ml_collections
import pytest

from s2l_jax.policies.diffusion_policy import PolicySpec


def test_unknown_policy_field_is_an_error():
    good = ml_collections.ConfigDict({"horizon": 16, "n_action_steps": 8, "num_inference_steps": 10})
    assert PolicySpec.from_config(good, 20, 2).num_inference_steps == 10
    bad = ml_collections.ConfigDict({"horizon": 16, "n_action_step": 8})
    with pytest.raises(ValueError, match="n_action_step"):
        PolicySpec.from_config(bad, 20, 2)
