"""MB-MF: the phase schedule, the settings' checks, exact resume in every phase, and the hand-overs on
InvertedPendulum."""
from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from torchrl_mbrl.bench.config import find_recipes
from torchrl_mbrl.finite import nonfinite_tensors
from torchrl_mbrl.recipe import ConfigError
from torchrl_mbrl.record import RunResults

RECIPES = find_recipes(Path(__file__).resolve().parents[2] / "recipes")

# tiny settings for plumbing tests: a 32x32 model, 50 candidates, 5 cloning epochs
TINY = ["env=Pendulum", "model_hidden_sizes=[32,32]", "population=50", "horizon=5", "bc_epochs=5", "bc_batch_size=100",
        "init_random_steps=200", "model_based_steps=600", "model_batch_steps=200", "dagger_iterations=2",
        "dagger_steps=150", "frames_per_batch=200", "relabel_chunk=50", "eval_episodes=1", "model_epochs=2"]


def test_the_schedule_follows_the_originals_phases(recipe_config):
    """MBBL's exp_1 settings on Pendulum (horizon 200): 1000 random steps, MPC batches of 1000 to 8000, 3 DAgger
    batches of 1750 rounded up to whole episodes (1800), then PPO batches of 1000."""
    module = RECIPES["mb_mf"].module()
    cfg = recipe_config("mb_mf", ["env=Pendulum", "run_dir=/tmp/unused"])
    s = module.Schedule.from_settings(cfg)
    assert (s.random_end, s.mb_end, s.ppo_start, s.total) == (1000, 8000, 8000 + 3 * 1800, 200000)
    assert [s.phase(t) for t in (0, 999, 1000, 7999, 8000, 13399, 13400)] == [
        "random", "random", "model_based", "model_based", "dagger", "dagger", "ppo"]
    ends, step = [], 0
    while step < 16000:
        step = s.batch_end(step)
        ends.append(step)
    assert ends == [1000, 2000, 3000, 4000, 5000, 6000, 7000, 8000, 9800, 11600, 13400, 14400, 15400, 16400]
    assert s.collector_frames == 200
    reacher = module.Schedule.from_settings(recipe_config("mb_mf", ["env=Reacher", "run_dir=/tmp/unused"]))
    assert (reacher.ppo_start, reacher.dagger_batch) == (8000 + 3 * 1750, 1750)  # 35 whole 50-step episodes


@pytest.mark.parametrize("override, message", [
    ("model_based_steps=500", "model_based_steps=500: the model-based phase includes the init_random_steps=1000"),
    ("bc_batch_size=8000", "bc_batch_size=8000: above the 7200 demonstrations"),
    ("total_steps=13000", "total_steps=13000: the random, model-based and DAgger phases take 13400 steps"),
    ("pretrain_whitening=true observation_norm=false", "pretrain_whitening=true: needs the policy's whitener"),
    ("dagger_actor=expert", "dagger_actor"),
    ("buffer_size=500", r"buffer_size=500: less than one batch of the model's data \(init_random_steps=1000, then "
                        r"model_batch_steps=1000\)"),
    ("init_random_steps=10 model_based_steps=20 model_batch_steps=10 dagger_iterations=0 bc_batch_size=5 "
     "total_steps=100", r"total_steps=100: less than one Pendulum episode \(200 steps\); no episode would be recorded"),
])
def test_bad_settings_are_refused_before_anything_runs(recipe_config, override, message):
    with pytest.raises(ConfigError, match=message):
        recipe_config("mb_mf", ["env=Pendulum", "run_dir=/tmp/unused", *override.split()])


def test_smoke_every_phase_runs_and_every_visited_state_is_relabelled(run_recipe, tmp_path):
    result = run_recipe("mb_mf", *TINY, "total_steps=1400", "logger=csv", run_dir=tmp_path / "run")
    assert result.status == "finished" and result.env_steps == 1400
    assert set(result.metrics) >= {"random_s", "model_based_s", "dagger_s", "ppo_s", "action_selection_s"}
    assert result.metrics["action_selections"] == 400  # the MPC acted in the model-based phase only
    assert len(result.eval_returns) == 3  # one deterministic episode after each of the three distillations
    state = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)["objects"]
    assert state["policy"]["_extra_state"]["active"] == "actor"
    demonstrations = state["cloning"]["dataset"]
    assert demonstrations["observation"].shape[0] == 600 + 2 * 200  # every played and every DAgger-visited state
    assert len(list((tmp_path / "run" / "logs").rglob("time/relabel_s.csv"))) == 1


OPTIONS = ["dagger_actor=distilled", "pretrain_whitening=true", "handover_log_std=-1"]  # the named improvements


@pytest.mark.parametrize("dies, options", [(400, []), (800, []), (1200, []), (800, OPTIONS)],
                         ids=["model_based", "dagger", "ppo", "dagger-options"])
def test_a_run_killed_in_any_phase_resumes_in_that_phase_exactly(run_recipe, tmp_path, monkeypatch, die_after,
                                                               one_thread, dies, options):
    common = [*TINY, *options, "total_steps=1400", "checkpoint_every=200", "logger=csv"]
    straight = run_recipe("mb_mf", *common, run_dir=tmp_path / "straight")
    with monkeypatch.context() as patch:
        die_after(patch, dies + 100)  # after the checkpoint at `dies`: the steps since are lost and redone
        with pytest.raises(KeyboardInterrupt):
            run_recipe("mb_mf", *common, run_dir=tmp_path / "killed")
    resumed = run_recipe("mb_mf", *common, "resume=true", run_dir=tmp_path / "killed")
    assert resumed.episode_returns == straight.episode_returns  # same actions, same env draws
    assert resumed.eval_returns == straight.eval_returns
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)["objects"]
    b = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)["objects"]
    assert all(torch.equal(a["policy"][k], b["policy"][k]) for k in a["policy"] if torch.is_tensor(a["policy"][k]))
    assert all(torch.equal(a["model"][k], b["model"][k]) for k in a["model"])
    assert torch.equal(a["cloning"]["dataset"]["action"], b["cloning"]["dataset"]["action"])
    assert RunResults.load(tmp_path / "killed" / "results.json").status == "finished"


def differences(a, b, path: str = "") -> list[str]:
    """Where two checkpoint trees differ: every tensor compared exactly (dtype and shape too), every other leaf by
    ``==``."""
    if torch.is_tensor(a) or torch.is_tensor(b):
        same = torch.is_tensor(a) and torch.is_tensor(b) and a.dtype == b.dtype and torch.equal(a, b)
        return [] if same else [path]
    if isinstance(a, dict) and isinstance(b, dict):
        if a.keys() != b.keys():
            return [f"{path} (keys)"]
        return [d for k in a for d in differences(a[k], b[k], f"{path}.{k}")]
    if isinstance(a, (list, tuple)) and isinstance(b, (list, tuple)):
        if len(a) != len(b):
            return [f"{path} (length)"]
        return [d for i, (x, y) in enumerate(zip(a, b)) for d in differences(x, y, f"{path}[{i}]")]
    return [] if a == b else [path]


def test_a_run_stopped_at_the_ppo_hand_over_resumes_bit_for_bit(run_recipe, tmp_path, monkeypatch, die_after,
                                                                 one_thread):
    """The checkpoint at the hand-over (step 800 here: 600 model-based steps, one DAgger batch of 200) holds the
    cloned policy. The straight process still carried behaviour cloning's last gradient on it, which PPO's
    first step added to its own; a resumed process has none. Two PPO batches after the hand-over."""
    common = [*TINY, "dagger_iterations=1", "total_steps=1200", "checkpoint_every=400", "logger=none"]
    straight = run_recipe("mb_mf", *common, run_dir=tmp_path / "straight")
    with monkeypatch.context() as patch:
        die_after(patch, 900)  # in the first PPO batch: the checkpoint at 800, the hand-over, is the last one
        with pytest.raises(KeyboardInterrupt):
            run_recipe("mb_mf", *common, run_dir=tmp_path / "killed")
    saved = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)
    assert saved["objects"]["policy"]["_extra_state"]["active"] == "actor" and saved["results"].env_steps == 800
    resumed = run_recipe("mb_mf", *common, "resume=true", run_dir=tmp_path / "killed")
    assert resumed.status == "finished" and resumed.env_steps == 1200
    assert (resumed.episode_returns, resumed.episode_steps) == (straight.episode_returns, straight.episode_steps)
    assert resumed.eval_returns == straight.eval_returns
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)["objects"]
    b = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)["objects"]
    assert differences(a, b) == []  # the policy, its whitener, the value net, PPO's Adam moments, model, buffer, envs


def test_a_nan_reward_in_the_ppo_phase_never_reaches_an_update(run_recipe, tmp_path, monkeypatch, nan_reward_at):
    """PPO takes over at step 800; the reward of step 850 is NaN. The steps whose advantages it reaches (800-849:
    it and those before it in its episode) are left out of that batch's update; the weights stay finite and the
    run finishes (without the guard the policy turned NaN, was checkpointed, and the run died 150 steps later)."""
    nan_reward_at(monkeypatch, "mb_mf", 850)
    result = run_recipe("mb_mf", *TINY, "dagger_iterations=1", "total_steps=1200", "checkpoint_every=400",
                        "logger=csv")
    assert result.status == "finished" and result.env_steps == 1200
    log = (tmp_path / "mb_mf" / "logs" / "scalars" / "data" / "rejected_transitions.csv").read_text().splitlines()
    assert [line.split(",") for line in log] == [["step", "value"]] + [[str(step), "50.0" if step == 1000 else "0.0"]
                                                                        for step in range(200, 1201, 200)]
    objects = torch.load(tmp_path / "mb_mf" / "checkpoint.pt", weights_only=False)["objects"]
    for name in ("policy", "critic", "ppo", "model", "model_trainer", "cloning"):
        assert nonfinite_tensors(objects[name]) == [], name  # the policy, its whitener, the value net, Adam's moments


def test_the_hand_overs_on_inverted_pendulum(run_recipe, one_thread):
    """Each hand-over keeps what the previous phase reached (paper: MB-MF ends at -182 on InvertedPendulum after
    PPO, random play about -205, so the end is not checked). Cut down for the CPU as the RS test: a 2x200 model,
    500 random steps then 5 MPC batches of 100 (500 x 10 random shooting), cloning in minibatches of 100, 2 DAgger
    batches of 400, one PPO batch. The clone plays DAgger and PPO, at log-std -1 (the named options; what ran,
    an untrained DAgger player and log-std 0, makes PPO's first batch noise). Seeds 0-2 (about 50 s each at
    one thread): the MPC's last episodes all -0.0; the clone of the model-based phase alone, median of 3
    deterministic episodes -58.1 / -92.7 / -99.4; after DAgger -0.0 for all; PPO's first batch (10 episodes)
    median -0.0 / -1.9 / -0.5."""
    result = run_recipe(
        "mb_mf", "env=InvertedPendulum", "logger=none", "model_hidden_sizes=[200,200]", "population=500",
        "horizon=10", "init_random_steps=500", "model_based_steps=1000", "model_batch_steps=100",
        "dagger_iterations=2", "dagger_steps=400", "bc_batch_size=100", "eval_episodes=3",
        "dagger_actor=distilled", "handover_log_std=-1", "total_steps=2800",
    )
    steps, returns = np.array(result.episode_steps), np.array(result.episode_returns)
    assert np.all(returns[(steps > 500) & (steps <= 1000)][-3:] > -5.0), returns  # the MPC
    clones = np.array(result.eval_returns).reshape(3, 3)  # after the model-based phase, after each DAgger batch
    assert np.median(clones[0]) >= -150 and np.median(clones[-1]) >= -20, clones
    first_ppo = returns[(steps > 1800) & (steps <= 2800)]
    assert len(first_ppo) == 10 and np.median(first_ppo) >= -50, first_ppo
