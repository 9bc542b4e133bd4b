"""A run's progress bar moves per action of its timed policy and shows a model fit's epochs and loss, inside
``with run:`` only; the reports cost nothing where no run listens."""
from __future__ import annotations

import copy
import logging
from contextlib import nullcontext

import pytest
import torch
from tensordict import TensorDict
from tensordict.nn import TensorDictModule

from torchrl_mbrl import progress
from torchrl_mbrl.modules import EnsembleWorldModel
from torchrl_mbrl.modules.gp import SparseGP
from torchrl_mbrl.record import Run
from torchrl_mbrl.trainers import DynamicsTrainer


def _run(tmp_path, **kw):
    run = Run(tmp_path / "run", algorithm="x", env="Pendulum", seed=0, total_steps=100, logger="none", **kw)
    run.progress.refresh_s = 0.0  # every report reaches the screen: the test sees each one
    return run


def _policy():
    return TensorDictModule(lambda x: -x[..., :1], in_keys=["observation"], out_keys=["action"])


def _batch(steps: int):
    td = TensorDict(batch_size=[steps])
    td["next", "reward"] = torch.ones(steps, 1)
    td["next", "done"] = torch.zeros(steps, 1, dtype=torch.bool)
    return td


def _transitions(n: int = 200) -> TensorDict:
    g = torch.Generator().manual_seed(0)
    obs, act = torch.randn(n, 3, generator=g), torch.randn(n, 1, generator=g)
    td = TensorDict(observation=obs, action=act, batch_size=[n])
    td["next", "observation"] = obs + 0.1 * act
    return td


def test_the_bar_moves_per_action_and_the_batch_end_sets_the_exact_count(tmp_path):
    run = _run(tmp_path)
    policy = run.time_actions(_policy())
    two_envs = TensorDict(observation=torch.ones(2, 3), batch_size=[2])
    policy(two_envs)  # outside the run's context: nobody listens
    assert run.progress.bar is None
    with run:
        for calls in range(1, 6):
            policy(two_envs)  # one step of each of the two envs
            assert run.progress.bar.n == 2 * calls
        run.record(_batch(12))  # what the collector's batch held: the exact count
        assert run.progress.bar.n == run.env_steps == 12
        copy.deepcopy(policy)(two_envs)  # a collector's copy of the policy reports too
        assert run.progress.bar.n == 14
    assert "ret=" in run.progress.bar.postfix and "fps=" in run.progress.bar.postfix
    run.finish()


def test_a_model_fit_shows_its_epoch_and_loss_during_the_fit(tmp_path):
    run = _run(tmp_path)
    model = EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(16,))
    trainer = DynamicsTrainer(model, epochs=4, holdout_ratio=0.0, seed=0)
    heard = []
    hear = run.progress.hear

    def spy(phase, values):
        hear(phase, values)
        heard.append(run.progress.bar.postfix)  # what the bar shows at each report, mid-fit

    with run:
        progress.add_listener(spy)  # hears in the run's place, then hands each report to it
        try:
            fit = trainer.fit(_transitions())
        finally:
            progress.remove_listener(spy)
    assert len(heard) == fit.epochs == 4
    assert [p.split("model_fit=")[1].split(" loss")[0] for p in heard] == ["epoch 1", "epoch 2", "epoch 3", "epoch 4"]
    assert f"loss {fit.train_loss[-1]:.4g}" in heard[-1]
    run.finish()


def test_a_gp_fit_reports_its_evaluations(tmp_path):
    run = _run(tmp_path)
    g = torch.Generator().manual_seed(0)
    x = torch.rand(40, 2, generator=g, dtype=torch.float64)
    gp = SparseGP(2, 1, num_inducing=8)
    with run:
        trace = gp.fit(x, x.sum(-1, keepdim=True).sin(), iterations=5, generator=g)
    assert f"model_fit=evaluation {len(trace)} objective" in run.progress.bar.postfix
    run.finish()


def test_refreshes_are_throttled(tmp_path):
    run = _run(tmp_path)
    run.progress.refresh_s = 3600.0
    policy = run.time_actions(_policy())
    with run:
        run.record(_batch(10))
        for _ in range(50):
            policy(TensorDict(observation=torch.ones(3)))
        assert run.progress.bar.n == 10 and run.progress.position == 60  # counted, not yet drawn
    run.finish()


def test_without_a_bar_the_log_line_names_the_fit(tmp_path, caplog):
    run = _run(tmp_path, progress=False)
    run.progress.log_every_s = 0.0
    model = EnsembleWorldModel(3, 1, num_members=1, hidden_sizes=(8,))
    with caplog.at_level(logging.INFO, logger="torchrl_mbrl.record.progress"), run:
        DynamicsTrainer(model, epochs=2, holdout_ratio=0.0, seed=0).fit(_transitions())
    assert run.progress.bar is None
    assert any("model_fit: epoch 2 loss" in r.getMessage() for r in caplog.records)
    run.finish()


def test_reports_reach_the_innermost_listener_only_and_none_outside():
    heard = []
    progress.report("model_fit", epoch=1)  # no listener: a no-op
    with progress.listening(lambda phase, values: heard.append(("outer", values))):
        with progress.listening(lambda phase, values: heard.append(("inner", values))):
            progress.report("model_fit", epoch=2)
        progress.report("model_fit", epoch=3)
    progress.report("model_fit", epoch=4)
    assert heard == [("inner", {"epoch": 2}), ("outer", {"epoch": 3})]
    progress.remove_listener(print)  # one that never listened: ignored


@pytest.mark.parametrize("fails", [False, True])
def test_the_run_stops_listening_when_its_block_ends(tmp_path, fails):
    run = _run(tmp_path)
    with pytest.raises(RuntimeError) if fails else nullcontext(), run:
        if fails:
            raise RuntimeError("boom")
    assert run.progress.hear not in progress._listeners
    if not fails:
        run.finish()
