"""A run checkpointed in the middle of an episode resumes that same episode: the env's live episode (simulator
state, step count, noise streams) and the collector's carrier come back, and the partial return is kept, so the
resumed run equals the straight one, episodes and weights alike."""
from __future__ import annotations

import pytest
import torch

from torchrl_mbrl.record import RunResults

# Pendulum's episodes are 200 steps; 50-step batches and a checkpoint every 150 steps: the checkpoints at 150 and
# 300 fall inside episodes
COMMON = {
    "sac": ["env=Pendulum", "logger=csv", "total_steps=400", "init_random_steps=100", "warmup_steps=100",
            "frames_per_batch=50", "batch_size=16", "utd_ratio=0.1", "hidden_sizes=[16,16]", "checkpoint_every=150",
            "obs_noise=0.05", "action_noise=0.05"],
    "ppo": ["env=Pendulum", "logger=csv", "total_steps=400", "frames_per_batch=50", "epochs=1", "value_epochs=1",
            "hidden_sizes=[16,16]", "checkpoint_every=150"],
}
WEIGHTS = {"sac": "actor", "ppo": "actor"}


@pytest.mark.parametrize("algo", sorted(COMMON))
def test_a_run_killed_inside_an_episode_resumes_it_exactly(run_recipe, tmp_path, monkeypatch, die_after, algo):
    straight = run_recipe(algo, *COMMON[algo], run_dir=tmp_path / "straight")
    with monkeypatch.context() as patch:
        die_after(patch, 250)  # after the checkpoint at 150, 150 steps into the first episode: 150-250 redone
        with pytest.raises(KeyboardInterrupt):
            run_recipe(algo, *COMMON[algo], run_dir=tmp_path / "killed")
    interrupted = RunResults.load(tmp_path / "killed" / "results.json")
    assert interrupted.status == "interrupted" and interrupted.episode_steps == [200]
    resumed = run_recipe(algo, *COMMON[algo], "resume=true", run_dir=tmp_path / "killed")
    assert resumed.episode_steps == straight.episode_steps == [200, 400]
    assert resumed.episode_lengths == [200, 200]
    assert resumed.episode_returns == straight.episode_returns
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)["objects"][WEIGHTS[algo]]
    b = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)["objects"][WEIGHTS[algo]]
    assert a.keys() == b.keys() and all(torch.equal(a[k], b[k]) for k in a if torch.is_tensor(a[k]))
