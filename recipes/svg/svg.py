"""SVG(1) with experience replay on any env (an MBBL suite env, ``gym:<id>``, ``dmc:<domain>-<task>``, a registered
name): a Gaussian policy improved by the one-step value gradient through a learned Gaussian model, on replayed real
transitions (torchrl_mbrl.objectives.SVG1Loss).

Stochastic Value Gradients, Heess et al. 2015, https://arxiv.org/abs/1510.09142 (Algorithm 4, SVG(1)-ER).

    python recipes/svg/svg.py env=Pendulum seed=0 total_steps=200000
    python recipes/svg/svg.py env=HalfCheetah logger=wandb resume=true
    python recipes/svg/svg.py env=gym:Pendulum-v1

The value gradient scores ``r(s, a)``: the suite's analytic reward, or off the suite the model's reward head (fitted
with the dynamics; a registered reward of ``(observation, action, next_observation)`` is not used, since the loss
scores the reward before the next state).

Each env step adds ``(s, a, r, s', log pi_b(a|s), loc, scale)`` to a 25k buffer; after each batch of steps
come as many updates, each one minibatch step of the model (Gaussian NLL), the value (importance-weighted
TD(0)) and the policy (SVG(1)). Logs ``train/episode_return``, ``train/loss_*``, ``train/importance_weight``,
``train/clip_fraction``, ``time/updates_per_s`` against env steps; writes ``run_dir/results.json``;
checkpoints every ``checkpoint_every`` steps.
"""
from __future__ import annotations

from dataclasses import dataclass

import torch
from tensordict import TensorDict
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase
from torchrl.objectives import SoftUpdate

from torchrl_mbrl.envs import Task, get_task
from torchrl_mbrl.finite import check_finite
from torchrl_mbrl.modules import EnsembleWorldModel, gaussian_actor, value_network
from torchrl_mbrl.modules.activations import ACTIVATIONS
from torchrl_mbrl.objectives import DynamicsLoss, SVG1Loss
from torchrl_mbrl.recipe import ReplaySettings, recipe_main, setting
from torchrl_mbrl.recipe.footprint import Plan, replay_plan
from torchrl_mbrl.record import Run, RunResults
from torchrl_mbrl.seeding import spawn_seeds
from torchrl_mbrl.suite import episode_budget_problems  # registers the suite's names with get_task
from torchrl_mbrl.trainers import drop_nonfinite


@dataclass
class SVGSettings(ReplaySettings):
    """The keys of ``config.yaml``: their types and ranges (the values are the YAML's); the shared ones are
    :class:`~torchrl_mbrl.recipe.ReplaySettings` (``lr`` is the policy's)."""

    model_hidden_sizes: list[int] = setting(ge=1)
    model_activation: str = setting(choices=ACTIVATIONS)
    value_lr: float = setting(gt=0)
    model_lr: float = setting(gt=0)
    max_importance_weight: float = setting(gt=0)
    kl_coeff: float = setting(ge=0)

    def relations(self):
        yield from super().relations()
        yield from episode_budget_problems(self.env, self.total_steps)


# ---- the harness's view of this recipe: its name, its row in the paper, its schedule ----------------------------
DISPLAY_NAME = "SVG"
PAPER_KEY = "svg"


def schedule(cfg: SVGSettings, total_steps: int) -> Plan:
    """Batches of ``frames_per_batch`` from step 0; updates (a model fit, a fixed amount, among them) start with
    the first batch that ends after ``warmup_steps``."""
    return replay_plan(total_steps, cfg.frames_per_batch, warmup_steps=cfg.warmup_steps,
                       checkpoint_every=cfg.checkpoint_every)


def make_env(task: Task, **kwargs) -> EnvBase:
    """The real env (``task.make``'s keywords): one function builds the training and the evaluation env."""
    return task.make(**kwargs)


class ModelReward(torch.nn.Module):
    """``r(o, a)``: a model's reward head (``learn_reward=True``), its parameters held fixed, so that SVG's policy
    gradient flows through the action alone and leaves no gradient on the model.

    Examples:
        >>> model = EnsembleWorldModel(3, 1, num_members=1, hidden_sizes=(8,), probabilistic=True, learn_reward=True)
        >>> ModelReward(model)(torch.zeros(5, 3), torch.zeros(5, 1)).shape
        torch.Size([5, 1])
    """

    def __init__(self, model: EnsembleWorldModel):
        super().__init__()
        self._model = (model,)  # not a submodule: the model's parameters stay the model's, in its own state

    def forward(self, observation: torch.Tensor, action: torch.Tensor) -> torch.Tensor:
        model = self._model[0]
        with TensorDict.from_module(model).detach().to_module(model):
            return model.predict(observation, action, return_reward=True)[1]


def train(cfg: SVGSettings) -> RunResults:
    run = Run.from_config(cfg.to_dict(), algorithm="svg")
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)

    # env, policy, value and model
    task = get_task(cfg.env)
    env = make_env(task, seed=cfg.seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device)
    eval_env = make_env(task, seed=spawn_seeds(cfg.seed, 3)[2], obs_noise=cfg.obs_noise,
                        action_noise=cfg.action_noise, device=device)
    learn_reward = task.definition is None  # r(s, a): the suite's analytic reward, else the model's head
    sizes = dict(hidden_sizes=tuple(cfg.hidden_sizes), activation=cfg.activation)
    actor = gaussian_actor(task.observation_dim, task.action_dim, state_dependent_std=True, **sizes).to(device)
    value = value_network(task.observation_dim, **sizes).to(device)
    model = EnsembleWorldModel(task.observation_dim, task.action_dim, num_members=1, probabilistic=True,
                               hidden_sizes=tuple(cfg.model_hidden_sizes), activation=cfg.model_activation,
                               learn_reward=learn_reward).to(device)

    # losses, target network, optimisers, buffer
    reward = ModelReward(model) if learn_reward else task.reward
    loss = SVG1Loss(actor, value, model, reward, gamma=cfg.gamma,
                    max_importance_weight=cfg.max_importance_weight, kl_coeff=cfg.kl_coeff)
    model_loss = DynamicsLoss(model)
    target_update = SoftUpdate(loss, tau=cfg.tau)
    optim_actor = torch.optim.Adam(loss.actor_network_params.values(True, True), lr=cfg.lr)
    optim_value = torch.optim.Adam(loss.value_network_params.values(True, True), lr=cfg.value_lr)
    optim_model = torch.optim.Adam(model.parameters(), lr=cfg.model_lr)
    buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device), batch_size=cfg.batch_size)

    def update() -> dict[str, torch.Tensor]:
        batch = buffer.sample()
        with run.timed("model_fit"):  # the model's step first: SVG1Loss reads the model's noise estimates with it fixed
            fit = model_loss(batch)
            (fit["loss_dynamics"] + fit["loss_logvar_bounds"] + fit["loss_weight_decay"]).backward()
            optim_model.step()
            optim_model.zero_grad()
        with run.timed("policy_update"):
            out = loss(batch)
            (out["loss_actor"] + out["loss_kl"] + out["loss_value"]).backward()  # the terms share no parameters
            for optim in (optim_actor, optim_value):
                optim.step()
                optim.zero_grad()
            target_update.step()
        return {"train/loss_actor": out["loss_actor"], "train/loss_value": out["loss_value"],
                "train/loss_model": fit["loss_dynamics"], "train/importance_weight": out["importance_weight"],
                "train/clip_fraction": out["clip_fraction"], "train/kl": out["kl"]}

    collector = Collector(env, run.time_actions(actor), frames_per_batch=run.collector_frames, total_frames=-1, device=device)
    state = {"actor": actor, "loss": loss, "optim_actor": optim_actor, "optim_value": optim_value,
             "optim_model": optim_model, "buffer": buffer, "env": env, "eval_env": eval_env}
    run.restore(state, collector)

    with run:
        for batch in run.collect(collector):  # collect, with the behaviour policy's log-prob, loc and scale
            run.record(batch)
            transitions, rejected = drop_nonfinite(batch)  # one NaN row would poison the model, value and policy
            buffer.extend(transitions)  # store
            metrics = {"data/rejected_transitions": rejected}
            if run.env_steps > cfg.warmup_steps:  # update, utd_ratio steps per env step
                with run.timed("model_fit"):  # re-whiten the model's inputs and targets on the whole buffer, once per batch
                    stored = buffer[:]
                    model.fit_normalizers(stored["observation"], stored["action"], stored["next", "observation"],
                                          **({"reward": stored["next", "reward"]} if learn_reward else {}))
                n_updates = max(1, int(cfg.utd_ratio * batch.numel()))
                with run.timed("policy_update") as update_time:  # each update's model step is model_fit time
                    for _ in range(n_updates):
                        metrics.update(update())
                metrics["time/updates_per_s"] = n_updates / update_time.seconds
                check_finite("SVG updates", actor=actor, value=value, model=model)  # fail here, not at a later action
            run.log(metrics)
            if cfg.eval_every and run.env_steps % cfg.eval_every == 0:  # the mean action
                run.evaluate(actor, eval_env, steps=cfg.eval_steps)
            run.end_of_batch(state)  # checkpoint when due
        return run.close(collector, state)


configure, main = recipe_main(train, SVGSettings, __file__)


if __name__ == "__main__":
    main()
