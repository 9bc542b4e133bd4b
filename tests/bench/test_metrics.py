"""The paper's metrics on synthetic results, against values computed by hand."""
from __future__ import annotations

import math

import numpy as np
import pytest

from torchrl_mbrl.bench import final_performance, learning_curve, mean_std, real_time
from torchrl_mbrl.bench.metrics import finite_episodes, nonfinite_episodes
from torchrl_mbrl.record import RunResults


def synthetic(total_steps: int, episode_len: int, returns: list[float], **kwargs) -> RunResults:
    steps = [episode_len * (i + 1) for i in range(len(returns))]
    return RunResults("algo", "Pendulum", 0, total_steps=total_steps, env_steps=steps[-1], episode_steps=steps,
                      episode_returns=returns, episode_lengths=[episode_len] * len(returns), **kwargs)


def test_final_performance_is_the_mean_over_the_last_5000_steps():
    # 200k steps of 1000-step episodes returning their index: the last 5000 steps hold episodes 195..199
    result = synthetic(200_000, 1000, [float(i) for i in range(200)])
    assert final_performance(result) == pytest.approx((195 + 196 + 197 + 198 + 199) / 5)
    # 200-step episodes: 25 episodes end in (195000, 200000]
    result = synthetic(200_000, 200, [float(i) for i in range(1000)])
    assert final_performance(result) == pytest.approx(np.mean(np.arange(975, 1000)))


def test_a_window_boundary_episode_counts_only_if_it_ends_inside():
    # episodes end at 3000, 6000, 9000, 12000: the 5000-step window (7000, 12000] holds the last two
    result = synthetic(12_000, 3000, [1.0, 2.0, 3.0, 10.0])
    assert final_performance(result) == pytest.approx(6.5)


def test_short_runs_use_their_last_half():
    result = synthetic(1000, 100, [float(i) for i in range(10)])  # window 500: episodes 5..9
    assert final_performance(result) == pytest.approx(7.0)
    assert math.isnan(final_performance(RunResults("a", "Pendulum", 0, total_steps=10)))


# 100-step episodes returning i**2: a short run counts its last half (episodes 5..9), a long one its last
# 5000 steps (episodes 1950..1999)
@pytest.mark.parametrize("total_steps, first", [(1000, 5), (200_000, 1950)])
def test_the_results_file_and_the_harness_compute_one_metric(total_steps, first):
    result = synthetic(total_steps, 100, [float(i) ** 2 for i in range(total_steps // 100)])
    expected = np.mean(np.arange(first, total_steps // 100) ** 2)
    assert result.final_performance() == final_performance(result) == pytest.approx(expected)
    assert result.final_performance(300) == final_performance(result, 300)


def test_mean_std_over_seeds_names_the_seeds_without_a_finite_metric():
    # the mean is over the finite seeds; the others are counted by position, not dropped unseen
    assert mean_std([1.0, float("nan"), 3.0, float("inf")]) == (2.0, 1.0, 2, (1, 3))
    mean, std, n, left_out = mean_std([float("nan")])
    assert math.isnan(mean) and math.isnan(std) and n == 0 and left_out == (0,)
    mean, std, n, left_out = mean_std([])
    assert math.isnan(mean) and math.isnan(std) and n == 0 and left_out == ()


def test_non_finite_episodes_are_named_and_left_out_of_the_metric_and_curve():
    # one faulty env step: episode 3 (ending at step 400) is NaN, and an evaluation episode is inf
    result = synthetic(1000, 100, [float(i) for i in range(10)], config={"frames_per_batch": 200})
    result.episode_returns[3] = float("nan")
    result.episode_returns[7] = None  # strict JSON's null, read back as it is
    result.eval_steps, result.eval_returns, result.eval_lengths = [500], [float("inf")], [100]
    assert nonfinite_episodes(result) == [("episode_returns", 3, 400), ("episode_returns", 7, 800),
                                          ("eval_returns", 0, 500)]
    finite = finite_episodes(result)
    assert finite.episode_steps == [100, 200, 300, 500, 600, 700, 900, 1000] and finite.eval_returns == []
    assert len(result.episode_returns) == 10, "the run itself is left as it is"
    # the last half (episodes 5..9) without the NaN one: 5, 6, 8, 9
    assert final_performance(finite) == pytest.approx(7.0)
    steps, values = learning_curve(result, smoothing=1)
    assert np.isfinite(values).all() and steps.tolist() == list(range(200, 1001, 200))
    assert values.tolist() == [0.5, 2.0, 4.5, 6.0, 8.5]  # the 400 and 800 windows hold one finite episode each
    assert finite_episodes(finite) is finite  # nothing to leave out: the same object


def test_learning_curve_is_a_sliding_window_of_five_iterations():
    # 100-step episodes, 200-step iterations: iteration k ends episodes 2k and 2k+1 (returns 0..19)
    result = synthetic(2000, 100, [float(i) for i in range(20)], config={"frames_per_batch": 200})
    steps, values = learning_curve(result)
    assert steps.tolist() == list(range(200, 2001, 200))
    # at step 200k' the window holds the episodes ending in the last 5 iterations: (200k'-1000, 200k']
    expected = [np.mean(np.arange(max(0, 2 * (k - 4)), 2 * (k + 1))) for k in range(10)]
    np.testing.assert_allclose(values, expected)


def test_learning_curve_holds_its_value_through_iterations_without_episodes():
    result = synthetic(1000, 1000, [5.0], config={"frames_per_batch": 100})
    result.env_steps = 1500
    steps, values = learning_curve(result, smoothing=1)
    assert steps.tolist() == [1000, 1100, 1200, 1300, 1400, 1500] and values.tolist() == [5.0] * 6
    with pytest.raises(ValueError, match="iteration_steps >= 1"):
        learning_curve(result, iteration_steps=0)


def test_real_time_compares_seconds_per_action_with_the_env_step():
    fast = synthetic(200, 200, [1.0], metrics={"action_selection_s": 0.01})  # Pendulum dt = 0.05 s
    slow = synthetic(200, 200, [1.0], metrics={"action_selection_s": 0.2})
    assert real_time(fast) is True and real_time(slow) is False
    assert real_time(synthetic(200, 200, [1.0])) is None
