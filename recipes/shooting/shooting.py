"""The shooting family: model-predictive control by random shooting or CEM, on a learned world model or the
true simulator. One loop, five variants, each a config of the paper's settings:

    python recipes/shooting/shooting.py --config-name rs        env=HalfCheetah   # MBBL's RS (Nagabandi et al. 2017)
    python recipes/shooting/shooting.py --config-name pets_rs   env=CartPole      # PETS-RS (Chua et al. 2018)
    python recipes/shooting/shooting.py --config-name pets_cem  env=CartPole      # PETS-CEM
    python recipes/shooting/shooting.py --config-name gt_rs     env=Hopper        # random shooting on the true dynamics
    python recipes/shooting/shooting.py --config-name gt_cem    env=Hopper horizon=50
    python recipes/shooting/shooting.py --config-name pets_cem  env=dmc/cartpole-swingup   # dm_control, learned reward

Per-env differences (planning depths, one episode per batch) are in ``env_overrides.yaml``, which the command
line beats. ``env`` is an MBBL suite name or ``dmc/<domain>-<task>`` (a dm_control task through TorchRL's
``DMControlEnv``, whose reward the ensemble learns). Logs ``train/episode_return``, ``time/planning_s``
(seconds per action), ``model/*`` and ``time/model_fit_s`` against env steps; writes ``run_dir/results.json``;
checkpoints every ``checkpoint_every`` steps (``resume=true`` continues).
"""
from __future__ import annotations

import logging
import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import EnvBase, InitTracker, TransformedEnv

from torchrl_mbrl.envs import ImaginedEnv, RewardFunction, TerminationFunction, add_noise
from torchrl_mbrl.envs.dm_control import dm_control_env
from torchrl_mbrl.envs.mujoco_sim import MujocoSimulator
from torchrl_mbrl.modules import EnsembleWorldModel
from torchrl_mbrl.planners import CEMOptimizer, MPCPlanner, RandomShootingOptimizer
from torchrl_mbrl.record import Run, RunResults, apply_env_overrides, command_line_keys
from torchrl_mbrl.seeding import spawn_seeds
from torchrl_mbrl.suite import env_spec, ground_truth_dynamics, make_env
from torchrl_mbrl.trainers import DynamicsTrainer, drop_nonfinite

HERE = Path(__file__).resolve().parent
log = logging.getLogger(__name__)
REWARDS = ("auto", "analytic", "learned")


def make_task(cfg: DictConfig, seed: int, device: torch.device) -> tuple[EnvBase, object]:
    """The real env and its suite definition (``None`` for a dm_control task: no analytic reward here)."""
    if cfg.env.startswith("dmc/"):
        env = dm_control_env(cfg.env, action_repeat=cfg.action_repeat, seed=seed, device=device)
        return add_noise(env, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, seed=seed), None
    if cfg.action_repeat != 1:
        raise ValueError(f"action_repeat={cfg.action_repeat}: the suite's envs keep MBBL's own frame skip (use 1)")
    env = make_env(cfg.env, seed=seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device,
                   termination_grace=cfg.termination_grace)
    return env, env_spec(cfg.env)


def make_optimizer(cfg: DictConfig) -> CEMOptimizer | RandomShootingOptimizer:
    if cfg.optimizer == "cem":
        return CEMOptimizer(
            population=cfg.population, num_elites=cfg.num_elites, iterations=cfg.cem_iterations,
            alpha=cfg.cem_alpha, init_variance=cfg.cem_init_variance, min_variance=cfg.cem_min_variance,
        )
    if cfg.optimizer == "random_shooting":
        return RandomShootingOptimizer(num_candidates=cfg.population)
    raise ValueError(f"unknown optimizer {cfg.optimizer!r}; valid: cem, random_shooting")


def train(cfg: DictConfig) -> RunResults:
    """One run of the variant ``cfg.algorithm``; ``cfg`` as :func:`configure` leaves it (env overrides merged)."""
    run = Run.from_config(OmegaConf.to_container(cfg, resolve=True), algorithm=cfg.algorithm)
    env_seed, planner_seed, model_seed = spawn_seeds(cfg.seed, 3)  # one independent stream each
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)

    # the real env; InitTracker marks episode starts so the planner drops those rows' warm start
    env, definition = make_task(cfg, env_seed, device)
    env = env.append_transform(InitTracker()) if isinstance(env, TransformedEnv) else TransformedEnv(env, InitTracker())
    if cfg.reward not in REWARDS:
        raise ValueError(f"unknown reward {cfg.reward!r}; valid: {', '.join(REWARDS)}")
    learn_reward = cfg.reward == "learned" or (cfg.reward == "auto" and definition is None)
    if definition is None and not learn_reward:
        raise ValueError(f"{cfg.env} has no analytic reward here: use reward=learned (or auto)")

    # dynamics: an ensemble refit on the replay buffer after every batch, or the true simulator
    learned = cfg.model != "ground_truth"
    if learned:
        obs_dim, act_dim = env.observation_spec["observation"].shape[-1], env.action_spec.shape[-1]
        model = EnsembleWorldModel(
            obs_dim, act_dim, num_members=cfg.num_members, hidden_sizes=tuple(cfg.hidden_sizes),
            activation=cfg.activation, probabilistic=cfg.model == "probabilistic",
            weight_decay=tuple(cfg.weight_decay) if OmegaConf.is_list(cfg.weight_decay) else cfg.weight_decay,
            propagation=cfg.propagation, sample_aleatoric=cfg.sample_aleatoric, learn_reward=learn_reward,
        ).to(device)
        trainer = DynamicsTrainer(
            model, lr=cfg.model_lr, batch_size=cfg.model_batch_size, epochs=cfg.model_epochs,
            holdout_ratio=cfg.holdout_ratio, max_holdout=cfg.max_holdout, bootstrap=cfg.num_members > 1,
            logger=run.logger, seed=model_seed,
        )
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device))
    else:
        if definition is None or learn_reward:
            raise ValueError(f"model=ground_truth needs an MBBL suite env with its analytic reward, got env={cfg.env}")
        model = ground_truth_dynamics(cfg.env)
        if isinstance(model.simulator, MujocoSimulator) and device.type != "cpu":
            raise ValueError("the MuJoCo ground-truth model runs on the CPU: use device=cpu")

    # the planner: imagined returns of candidate action sequences, the env's reward and termination
    imagined = ImaginedEnv(
        model, env=env, reward=None if learn_reward else RewardFunction(definition),
        termination=None if definition is None else TerminationFunction(definition),
        termination_handling=cfg.termination, termination_penalty=cfg.termination_penalty, autocast=cfg.autocast,
        device=device,
    )
    planner = MPCPlanner(imagined, make_optimizer(cfg), horizon=cfg.horizon, num_particles=cfg.num_particles,
                         warm_start=cfg.optimizer == "cem", seed=planner_seed)
    timed_planner = run.time_actions(planner)
    collector = Collector(
        env, timed_planner, frames_per_batch=cfg.frames_per_batch, total_frames=-1, device=device,
        init_random_frames=cfg.init_random_steps if learned else 0,
    )
    state = {"env": env, "planner": planner}
    if learned:
        state.update(model=model, trainer=trainer, buffer=buffer)
    run.restore(state, collector)

    nonfinite_before = 0
    with run:
        for batch in run.collect(collector):  # uniform random actions for init_random_steps, then the planner
            run.record(batch)
            metrics = {}
            if (planning_s := timed_planner.lap()) is not None:  # seconds per action in this batch
                metrics["time/planning_s"] = planning_s
            metrics["plan/nonfinite_returns"] = planner.nonfinite_returns - nonfinite_before  # ranked lowest
            nonfinite_before = planner.nonfinite_returns
            if learned:
                transitions, rejected = drop_nonfinite(batch)  # one NaN row would poison every refit
                if rejected:
                    log.warning("rejected %d transitions with non-finite values at env step %d", rejected, run.env_steps)
                metrics["data/rejected_transitions"] = rejected
                buffer.extend(transitions)  # store
                start = time.perf_counter()
                fit = trainer.fit(buffer)  # refit the model on every transition so far
                metrics.update({"model/final_train_loss": fit.train_loss[-1],
                                "time/model_fit_s": time.perf_counter() - start})
            run.log(metrics)
            run.end_of_batch(state)  # checkpoint when due
        return run.close(collector, state)


def configure(cfg: DictConfig, command_line: list[str] = ()) -> DictConfig:
    """The variant's config with its ``env_overrides.yaml`` entry for ``cfg.env`` merged in, except the keys
    the command line set."""
    return apply_env_overrides(cfg, HERE / "env_overrides.yaml", section=cfg.algorithm,
                               explicit=command_line_keys(command_line))


@hydra.main(config_path=".", config_name="pets_cem", version_base=None)
def main(cfg: DictConfig) -> None:
    train(configure(cfg, HydraConfig.get().overrides.task))


if __name__ == "__main__":
    main()
