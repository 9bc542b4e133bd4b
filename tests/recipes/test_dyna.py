"""The Dyna recipes (ME-TRPO, SLBO, MB-MPO): smoke runs, the original's loop structure, exact resume and extension,
non-finite imagination dropped or refused, and learning."""
from __future__ import annotations

import numpy as np
import pytest
import torch

from torchrl_mbrl.bench.config import find_recipes
from torchrl_mbrl.collectors import ImaginedCollector
from torchrl_mbrl.envs import ImaginedEnv
from torchrl_mbrl.finite import NonFiniteError, nonfinite_tensors
from torchrl_mbrl.record import RunResults
from torchrl_mbrl.trainers import DynamicsTrainer

TINY = {
    "me_trpo": ["total_steps=600", "random_paths=1", "onpolicy_paths=1", "num_members=2", "hidden_sizes=[16]",
                "model_epochs=5", "imagined_steps=400", "trpo_iterations=2", "policy_hidden_sizes=[8]"],
    "slbo": ["total_steps=400", "stage_steps=200", "hidden_sizes=[16]", "inner_rounds=2", "model_steps=3",
             "trpo_updates=2", "imagined_steps=200", "eval_steps=200", "value_epochs=1", "policy_hidden_sizes=[8]"],
    "mb_mpo": ["total_steps=600", "init_random_steps=200", "tasks=2", "num_members=2", "hidden_sizes=[16]",
               "model_epochs=3", "rollouts_per_task=2", "maml_steps=2", "imagined_horizon=20", "policy_hidden_sizes=[8]"],
}
# (total steps, the step at which the killed run dies): each after a checkpoint, so the resume starts mid-run
RESUME = {"me_trpo": (800, 600), "slbo": (800, 600), "mb_mpo": (1000, 1000)}
# (the first budget, the extended one): each first budget ends on a real batch, as a finished run does
EXTEND = {"me_trpo": (400, 600), "slbo": (400, 600), "mb_mpo": (600, 1000)}


@pytest.mark.parametrize("algo", sorted(TINY))
def test_smoke(run_recipe, tmp_path, algo):
    result = run_recipe(algo, "env=Pendulum", "logger=csv", *TINY[algo])
    steps = int(TINY[algo][0].split("=")[1])
    assert result.status == "finished" and result.env_steps == steps
    assert result.episode_steps == list(range(200, steps + 1, 200))
    saved = RunResults.load(tmp_path / algo / "results.json")
    assert saved.algorithm == algo and (tmp_path / algo / "checkpoint.pt").exists()
    scalars = tmp_path / algo / "logs" / "scalars"
    phases = ("time/adaptation_s", "time/outer_step_s", "imagined/post_return") if algo == "mb_mpo" else \
        ("time/policy_update_s", "imagined/return")
    for name in ("train/kl", "time/model_fit_s", "time/imagination_s", *phases):
        assert (scalars / f"{name}.csv").exists(), name
    if algo == "slbo":  # the metric: the sampled policy on the real env after each stage
        assert saved.metric_stream == "eval" and saved.eval_steps == [200, 400]
    else:
        assert saved.metric_stream == "train"


def test_me_trpo_runs_the_originals_loop(run_recipe, monkeypatch):
    """Random paths, then per real batch: one fit, a log-std reset, trpo_iterations TRPO steps on imagined
    batches of the original's size, and none after the last batch."""
    recipe = find_recipes()["me_trpo"].module()
    calls = []
    rollout, fit, reset = ImaginedCollector.rollout, DynamicsTrainer.fit, recipe.reset_log_std
    monkeypatch.setattr(ImaginedCollector, "rollout", lambda self, **kw: calls.append(("rollout", self.frames_per_batch)) or rollout(self, **kw))
    monkeypatch.setattr(DynamicsTrainer, "fit", lambda self, data, **kw: calls.append(("fit", len(data))) or fit(self, data, **kw))
    monkeypatch.setattr(recipe, "reset_log_std", lambda actor, value: calls.append(("reset", value)) or reset(actor, value))
    run_recipe("me_trpo", "env=Pendulum", "logger=none", *TINY["me_trpo"], "total_steps=800", "imagined_steps=500")
    # 500 steps of H=200: rounds of 2 parallel rollouts until 500 are done, 2 rounds: 800 steps
    per_phase = [("reset", 0.0), ("rollout", 800), ("rollout", 800)]
    assert calls == [("fit", 200), *per_phase, ("fit", 400), *per_phase, ("fit", 600), *per_phase]


def test_compile_imagination_runs_the_imagined_steps_compiled(run_recipe, monkeypatch):
    compiled = []
    build = ImaginedCollector._compiled
    monkeypatch.setattr(ImaginedCollector, "_compiled", lambda self: compiled.append(self) or build(self))
    result = run_recipe("me_trpo", "env=Pendulum", "logger=none", *TINY["me_trpo"], "compile_imagination=true")
    assert result.status == "finished" and len(compiled) == 4  # every batch (2 phases x 2 TRPO steps) ...
    assert compiled[0].compile  # ... and no fallback to eager


@pytest.mark.parametrize("algo", sorted(TINY))
def test_resume_continues_exactly(run_recipe, tmp_path, monkeypatch, die_after, one_thread, algo):
    total, dies = RESUME[algo]
    common = ["env=Pendulum", "logger=csv", "checkpoint_every=400", *TINY[algo][1:], f"total_steps={total}"]
    straight = run_recipe(algo, *common, run_dir=tmp_path / "straight")
    with monkeypatch.context() as patch:
        die_after(patch, dies)  # after a checkpoint: the steps since are lost and redone
        with pytest.raises(KeyboardInterrupt):
            run_recipe(algo, *common, run_dir=tmp_path / "killed")
    resumed = run_recipe(algo, *common, "resume=true", run_dir=tmp_path / "killed")
    assert resumed.episode_returns == straight.episode_returns  # same actions, same env draws
    assert resumed.eval_returns == straight.eval_returns
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)["objects"]
    b = torch.load(tmp_path / "killed" / "checkpoint.pt", weights_only=False)["objects"]
    for name in ("actor", "model"):
        assert all(torch.equal(a[name][k], b[name][k]) for k in a[name]), name
    assert RunResults.load(tmp_path / "killed" / "results.json").status == "finished"


def _scalars(run_dir, name: str) -> list[tuple[int, float]]:
    header, *lines = (run_dir / "logs" / "scalars" / f"{name}.csv").read_text().splitlines()
    assert header == "step,value"
    return [(int(float(step)), float(value)) for step, value in (line.split(",") for line in lines)]


def _nan_predictions(monkeypatch, at_call: int | None):
    """``ImaginedEnv._predict`` predicts a NaN in entry 0 of row 0 at its ``at_call``-th call (1-based), once;
    ``None``: every prediction is NaN (a broken model)."""
    predict, calls = ImaginedEnv._predict, []

    def faulty(self, obs, action, members, generator):
        next_obs, reward = predict(self, obs, action, members, generator)
        calls.append(1)
        if at_call is None:
            return next_obs * float("nan"), reward
        if len(calls) == at_call:
            next_obs = next_obs.clone()
            next_obs[0, 0] = float("nan")
        return next_obs, reward

    monkeypatch.setattr(ImaginedEnv, "_predict", faulty)
    return calls


# the call that goes NaN: in the first policy phase's first batch (ME-TRPO and SLBO: H=200; MB-MPO: H=20)
NAN_AT = {"me_trpo": 50, "slbo": 50, "mb_mpo": 10}
LEARNERS = {"me_trpo": ("actor", "baseline", "model"), "slbo": ("actor", "critic", "optim_critic", "model"),
            "mb_mpo": ("actor", "behaviour", "model")}


@pytest.mark.parametrize("algo", sorted(TINY))
def test_a_nan_imagined_step_drops_its_rollout_and_the_run_learns_on(run_recipe, tmp_path, monkeypatch, algo):
    calls = _nan_predictions(monkeypatch, NAN_AT[algo])
    wider = ["imagined_steps=400"] if algo == "slbo" else []  # SLBO's tiny batch is one rollout: two, so one is left
    result = run_recipe(algo, "env=Pendulum", "logger=csv", *TINY[algo], *wider)
    assert len(calls) > NAN_AT[algo] and result.status == "finished"
    rejected = _scalars(tmp_path / algo, "imagined/rejected_rollouts")
    # the one rollout, counted where it fell (MB-MPO: and one finite rollout of the other task, to keep them equal)
    expected = 2 if algo == "mb_mpo" else 1
    assert rejected[0][1] == expected and sum(value for _, value in rejected) == expected
    objects = torch.load(tmp_path / algo / "checkpoint.pt", weights_only=False)["objects"]
    for name in LEARNERS[algo]:
        assert nonfinite_tensors(objects[name]) == [], name
    if algo == "slbo":  # the value net stayed finite, so its loss did (it was NaN from the first stage on)
        assert all(np.isfinite(value) for _, value in _scalars(tmp_path / algo, "train/loss_critic"))


@pytest.mark.parametrize(("algo", "phase"), [
    ("me_trpo", "ME-TRPO policy phase: all 2 imagined rollouts"),
    ("slbo", "SLBO policy phase: all 1 imagined rollouts"),
    ("mb_mpo", "MB-MPO pre-adaptation imagination: all 2 imagined rollouts of task 0"),
])
def test_an_all_nan_model_fails_naming_the_phase_and_the_model(run_recipe, tmp_path, monkeypatch, algo, phase):
    _nan_predictions(monkeypatch, None)
    model = r"the model \(EnsembleWorldModel\) predicts non-finite values$"
    with pytest.raises(NonFiniteError, match=rf"^{phase} .*: {model}"):
        run_recipe(algo, "env=Pendulum", "logger=none", *TINY[algo])
    saved = RunResults.load(tmp_path / algo / "results.json")
    assert saved.status == "failed" and phase in saved.error


def test_a_value_net_that_goes_nan_fails_slbo_naming_the_phase(run_recipe, tmp_path, monkeypatch):
    """The finite check behind the dropped rollouts: a critic that turns NaN anyway (here its output) stops the
    run at the first update, where it would otherwise freeze the policy and finish."""
    recipe = find_recipes()["slbo"].module()
    value_network = recipe.value_network

    def nan_critic(*args, **kwargs):
        critic = value_network(*args, **kwargs)
        critic.module.register_forward_hook(lambda module, inputs, output: output * float("nan"))
        return critic

    monkeypatch.setattr(recipe, "value_network", nan_critic)
    with pytest.raises(NonFiniteError, match=r"^SLBO TRPO update and value fit: advantage went non-finite .*critic"):
        run_recipe("slbo", "env=Pendulum", "logger=none", *TINY["slbo"])
    assert RunResults.load(tmp_path / "slbo" / "results.json").status == "failed"


def _tensor_leaves(tree, prefix=""):
    if torch.is_tensor(tree):
        yield prefix, tree
    elif isinstance(tree, dict):
        for key, value in tree.items():
            yield from _tensor_leaves(value, f"{prefix}.{key}")
    elif isinstance(tree, (list, tuple)):
        for i, value in enumerate(tree):
            yield from _tensor_leaves(value, f"{prefix}[{i}]")


@pytest.mark.parametrize("algo", sorted(TINY))
def test_a_finished_run_extended_equals_the_straight_run(run_recipe, tmp_path, one_thread, algo):
    """A finished run resumed with a larger total_steps continues as if that had been the budget: a last batch
    whose policy phase was skipped (nothing would have used it) has it done first."""
    first, total = EXTEND[algo]
    common = ["env=Pendulum", "logger=csv", *TINY[algo][1:]]
    straight = run_recipe(algo, *common, f"total_steps={total}", run_dir=tmp_path / "straight")
    assert run_recipe(algo, *common, f"total_steps={first}", run_dir=tmp_path / "extended").env_steps == first
    extended = run_recipe(algo, *common, f"total_steps={total}", "resume=true", run_dir=tmp_path / "extended")
    assert extended.status == "finished" and extended.env_steps == total
    assert extended.episode_returns == straight.episode_returns and extended.eval_returns == straight.eval_returns
    a = torch.load(tmp_path / "straight" / "checkpoint.pt", weights_only=False)
    b = torch.load(tmp_path / "extended" / "checkpoint.pt", weights_only=False)
    leaves_a, leaves_b = dict(_tensor_leaves(a["objects"])), dict(_tensor_leaves(b["objects"]))
    assert leaves_a.keys() == leaves_b.keys()
    # the collector's trajectory counter restarts with every resumed collector (Run.restore); nothing reads it
    differ = [k for k in leaves_a if not torch.equal(leaves_a[k], leaves_b[k]) and not k.endswith("collector.traj_ids")]
    assert differ == []  # networks, optimisers, baseline, buffer rows, imagination streams, env RNGs
    assert all(torch.equal(x, y) for (_, x), (_, y) in zip(_tensor_leaves(a["rng"]), _tensor_leaves(b["rng"])))


def test_me_trpo_learns_pendulum(run_recipe, one_thread):
    """Random play scores about -220 on Pendulum (paper: ME-TRPO 177.3 at 200k steps). Cut down for the CPU: a
    5 x 200x200 ensemble, 10k imagined steps per TRPO step, 1000 random + 5 x 1000 on-policy steps. Seeds 0-2
    reached medians of the last 5 episodes of 190.7, 172.1 and 181.6 (about 70 s each at
    1 thread); the bar is 100."""
    result = run_recipe("me_trpo", "env=Pendulum", "logger=none", "hidden_sizes=[200,200]",
                     "imagined_steps=10000", "random_paths=5", "onpolicy_paths=5", "total_steps=6000")
    assert np.median(result.episode_returns[-5:]) >= 100, result.episode_returns


def test_slbo_learns_pendulum(run_recipe, one_thread):
    """Random play scores about -220 on Pendulum (paper: SLBO 173.5 at 200k steps). Cut down for the CPU: 3
    stages of 2000 real steps, each 5 x (100 model steps + 10 TRPO updates on 4000 imagined steps). Seeds 0-2
    reached medians of the last 5 evaluation episodes of 136.8, 150.8 and 180.8 (about 75 s each at
    1 thread); the bar is 100."""
    result = run_recipe("slbo", "env=Pendulum", "logger=none", "stage_steps=2000", "total_steps=6000",
                     "inner_rounds=5", "trpo_updates=10", "eval_steps=1000")
    assert np.median(result.eval_returns[-5:]) >= 100, result.eval_returns


def test_mb_mpo_learns_pendulum(run_recipe, one_thread):
    """Random play scores about -220 on Pendulum (paper: MB-MPO 171.2 at 200k steps). Cut down for the CPU: 5
    tasks on 5 x 200x200 members, 10 rollouts per task, 10 MAML steps per iteration, 1000 random + 5 x 1000 real
    steps. Seeds 0-2 reached medians of the last 5 episodes of 191.5, 170.5 and 182.1 (about 2 minutes each at
    1 thread); the bar is 100."""
    result = run_recipe("mb_mpo", "env=Pendulum", "logger=none", "tasks=5", "rollouts_per_task=10", "maml_steps=10",
                        "hidden_sizes=[200,200]", "total_steps=6000", "init_random_steps=1000")
    assert np.median(result.episode_returns[-5:]) >= 100, result.episode_returns
