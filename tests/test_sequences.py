"""Hand-checked DP sequence windows and student context windows on tiny buffers."""

import time

import numpy as np
import pytest

from s2l_jax.data.sequences import context_windows, gather_windows, make_window_indices


def _reference_indices(ends, horizon, pad_before, pad_after):
    """Plain-loop restatement of DP's window rule, to cross-check the vectorised version."""
    rows, start = [], 0
    for end in ends:
        length = end - start
        for rel in range(-pad_before, length - horizon + pad_after + 1):
            b0, b1 = max(rel, 0) + start, min(rel + horizon, length) + start
            rows.append([b0, b1, b0 - (rel + start), horizon - ((rel + horizon + start) - b1)])
        start = end
    return np.array(rows, dtype=np.int64).reshape(-1, 4)


def test_windows_two_episodes_hand_computed():
    # episodes of length 3 (rows 0..2) and 4 (rows 3..6); horizon 4, pad_before 1, pad_after 2
    idx = make_window_indices(np.array([3, 7]), horizon=4, pad_before=1, pad_after=2)
    expected = [
        [0, 3, 1, 4],  # starts one before episode 0: slot 0 padded with row 0
        [0, 3, 0, 3],
        [1, 3, 0, 2],  # ends two past episode 0: slots 2, 3 padded with row 2
        [3, 6, 1, 4],
        [3, 7, 0, 4],
        [4, 7, 0, 3],
        [5, 7, 0, 2],
    ]
    np.testing.assert_array_equal(idx, expected)
    buffer = np.arange(7) * 10
    windows = gather_windows(buffer, idx, horizon=4)
    np.testing.assert_array_equal(
        windows,
        [
            [0, 0, 10, 20],
            [0, 10, 20, 20],
            [10, 20, 20, 20],
            [30, 30, 40, 50],
            [30, 40, 50, 60],
            [40, 50, 60, 60],
            [50, 60, 60, 60],
        ],
    )


def test_windows_trailing_axes_and_short_episode():
    # episode 0 (length 2) is shorter than the horizon without padding: no windows from it
    idx = make_window_indices(np.array([2, 7]), horizon=4)
    np.testing.assert_array_equal(idx, [[2, 6, 0, 4], [3, 7, 0, 4]])
    obs = np.arange(7 * 3).reshape(7, 1, 3)
    windows = gather_windows(obs, idx, horizon=4)
    assert windows.shape == (2, 4, 1, 3)
    np.testing.assert_array_equal(windows[1], obs[3:7])


def test_windows_episode_mask_and_pad_clamp():
    idx = make_window_indices(
        np.array([3, 7]), horizon=4, pad_before=1, pad_after=2, episode_mask=[False, True]
    )
    assert len(idx) == 4 and idx[0].tolist() == [3, 6, 1, 4]
    # pads beyond horizon - 1 are clamped like DP's sampler
    np.testing.assert_array_equal(
        make_window_indices(np.array([5]), horizon=2, pad_before=9, pad_after=9),
        make_window_indices(np.array([5]), horizon=2, pad_before=1, pad_after=1),
    )


@pytest.mark.parametrize("horizon,pad_before,pad_after", [(16, 1, 7), (1, 0, 0), (5, 4, 4), (3, 0, 2)])
def test_windows_match_reference(horizon, pad_before, pad_after):
    rng = np.random.default_rng(0)
    ends = np.cumsum(rng.integers(1, 40, size=12))
    np.testing.assert_array_equal(
        make_window_indices(ends, horizon, pad_before, pad_after),
        _reference_indices(ends, horizon, pad_before, pad_after),
    )


def test_windows_are_fast_for_100k():
    ends = np.cumsum(np.full(500, 300))  # 150k steps, DP Push-T defaults
    actions = np.random.default_rng(0).normal(size=(int(ends[-1]), 2)).astype(np.float32)
    t0 = time.perf_counter()
    idx = make_window_indices(ends, horizon=16, pad_before=1, pad_after=7)
    windows = gather_windows(actions, idx, horizon=16)
    elapsed = time.perf_counter() - t0
    assert len(idx) == 500 * (300 - 16 + 7 + 1 + 1) and windows.shape == (len(idx), 16, 2)
    assert elapsed < 2.0, elapsed


def test_context_windows_hand_computed():
    actions = np.arange(7, dtype=np.float32)[:, None]  # a_t = t; episodes rows 0..2 and 3..6
    ctx, mask, label = context_windows(actions, np.array([3, 7]), context=2, horizon=3)
    assert ctx.shape == (7, 2, 1) and mask.shape == (7, 2) and label.shape == (7, 3, 1)
    np.testing.assert_array_equal(ctx[..., 0], [[0, 0], [0, 0], [0, 1], [3, 3], [3, 3], [3, 4], [4, 5]])
    np.testing.assert_array_equal(
        mask,
        [
            [False, False],
            [False, True],
            [True, True],
            [False, False],
            [False, True],
            [True, True],
            [True, True],
        ],
    )
    np.testing.assert_array_equal(
        label[..., 0], [[0, 1, 2], [1, 2, 2], [2, 2, 2], [3, 4, 5], [4, 5, 6], [5, 6, 6], [6, 6, 6]]
    )


def test_context_windows_offset_puts_the_current_action_at_the_executed_slot():
    actions = np.arange(7, dtype=np.float32)[:, None]  # a_t = t; episodes rows 0..2 and 3..6
    ctx0, mask0, _ = context_windows(actions, np.array([3, 7]), context=2, horizon=3)
    ctx, mask, label = context_windows(actions, np.array([3, 7]), context=2, horizon=3, offset=1)
    # label = a_{t-1} .. a_{t+1}, clamped to the episode: slot 1 is a_t; the context does not move
    np.testing.assert_array_equal(
        label[..., 0], [[0, 0, 1], [0, 1, 2], [1, 2, 2], [3, 3, 4], [3, 4, 5], [4, 5, 6], [5, 6, 6]]
    )
    np.testing.assert_array_equal(label[:, 1, 0], np.arange(7))
    np.testing.assert_array_equal(ctx, ctx0)
    np.testing.assert_array_equal(mask, mask0)
    with pytest.raises(ValueError, match="offset"):
        context_windows(actions, np.array([7]), context=2, horizon=3, offset=3)


def test_context_windows_zero_context_and_errors():
    actions = np.ones((5, 2))
    ctx, mask, label = context_windows(actions, np.array([5]), context=0, horizon=1)
    assert ctx.shape == (5, 0, 2) and mask.shape == (5, 0)
    np.testing.assert_array_equal(label[:, 0], actions)
    with pytest.raises(ValueError, match="episode_ends"):
        context_windows(actions, np.array([4]), context=2, horizon=1)
    with pytest.raises(ValueError, match="strictly increasing"):
        make_window_indices(np.array([3, 3, 5]), horizon=2)
