"""The shooting family (RS, PETS-RS, PETS-CEM, GT-RS, GT-CEM): MPC on a learned ensemble or the true simulator.

One loop for all five; each recipe is an entry point with its own ``config.yaml`` (the paper's
recommended settings) and ``env_overrides.yaml`` (per-env differences, e.g. planning horizons), which the
command line overrides in turn:

    logger, env, planner and model -> Collector (the planner as its policy; ``init_random_steps`` of
    uniform actions first) -> after every batch: replay buffer, episode returns, model refit
    (learned models only), checkpoint.
"""
from __future__ import annotations

import time
from pathlib import Path

import hydra
import torch
from hydra.core.hydra_config import HydraConfig
from omegaconf import DictConfig, OmegaConf
from torchrl.collectors import Collector
from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer
from torchrl.envs import InitTracker, TransformedEnv

from torchrl_mbrl.envs import GroundTruthDynamics, ImaginedEnv, env_spec, make_env
from torchrl_mbrl.envs.mujoco_sim import MujocoSimulator
from torchrl_mbrl.modules import EnsembleWorldModel
from torchrl_mbrl.planners import CEMOptimizer, MPCPlanner, RandomShootingOptimizer
from torchrl_mbrl.record import Run, RunResults
from torchrl_mbrl.trainers import DynamicsTrainer


def apply_env_overrides(cfg: DictConfig, recipe_dir: Path, cli_overrides: list[str]) -> DictConfig:
    """Merge ``env_overrides.yaml[cfg.env]`` into ``cfg``, except keys given on the command line."""
    path = recipe_dir / "env_overrides.yaml"
    if not path.exists():
        return cfg
    table = OmegaConf.load(path).get(cfg.env, {})
    explicit = {o.split("=", 1)[0].lstrip("+~") for o in cli_overrides}
    for key, value in table.items():
        if key not in cfg:
            raise KeyError(f"{path}: {cfg.env}.{key} is not a config key")
        if key not in explicit:
            cfg[key] = value
    return cfg


def make_planner(cfg: DictConfig, model: torch.nn.Module) -> MPCPlanner:
    imagined = ImaginedEnv(model, cfg.env, termination=cfg.termination, termination_penalty=cfg.termination_penalty)
    if cfg.optimizer == "cem":
        optimizer = CEMOptimizer(
            population=cfg.population, num_elites=cfg.num_elites, iterations=cfg.cem_iterations,
            alpha=cfg.cem_alpha, init_variance=cfg.cem_init_variance, min_variance=cfg.cem_min_variance,
        )
    elif cfg.optimizer == "random_shooting":
        optimizer = RandomShootingOptimizer(num_candidates=cfg.population)
    else:
        raise ValueError(f"unknown optimizer {cfg.optimizer!r}; valid: cem, random_shooting")
    return MPCPlanner(
        imagined, optimizer, horizon=cfg.horizon, num_particles=cfg.num_particles,
        warm_start=cfg.optimizer == "cem", autocast=cfg.autocast, seed=cfg.seed,
    )


def train(cfg: DictConfig, algorithm: str) -> RunResults:
    run = Run.from_config(OmegaConf.to_container(cfg, resolve=True), algorithm=algorithm)
    torch.manual_seed(cfg.seed)
    device = torch.device(cfg.device)
    spec = env_spec(cfg.env)

    # the real env; InitTracker marks episode starts so the planner drops its warm start there
    env = TransformedEnv(
        make_env(cfg.env, seed=cfg.seed, obs_noise=cfg.obs_noise, action_noise=cfg.action_noise, device=device,
                 termination_grace=cfg.termination_grace),
        InitTracker(),
    )

    # dynamics: the true simulator, or an ensemble refit on the replay buffer after every batch
    learned = cfg.model != "ground_truth"
    if learned:
        model = EnsembleWorldModel(
            spec.observation_dim, spec.action_dim, num_members=cfg.num_members, hidden_sizes=tuple(cfg.hidden_sizes),
            activation=cfg.activation, probabilistic=cfg.model == "probabilistic",
            weight_decay=tuple(cfg.weight_decay) if OmegaConf.is_list(cfg.weight_decay) else cfg.weight_decay,
            propagation=cfg.propagation, sample_aleatoric=cfg.sample_aleatoric,
        ).to(device)
        trainer = DynamicsTrainer(
            model, lr=cfg.model_lr, batch_size=cfg.model_batch_size, epochs=cfg.model_epochs,
            holdout_ratio=cfg.holdout_ratio, max_holdout=cfg.max_holdout, bootstrap=cfg.num_members > 1,
            logger=run.logger, seed=cfg.seed,
        )
        buffer = TensorDictReplayBuffer(storage=LazyTensorStorage(cfg.buffer_size, device=device))
    else:
        model = GroundTruthDynamics(cfg.env)
        if isinstance(model.simulator, MujocoSimulator) and device.type != "cpu":
            raise ValueError("the MuJoCo ground-truth model runs on the CPU: use device=cpu")
    planner = make_planner(cfg, model)
    timed_planner = run.time_actions(planner)
    collector = Collector(
        env, timed_planner, frames_per_batch=cfg.frames_per_batch, total_frames=-1, device=device,
        init_random_frames=cfg.init_random_steps if learned else 0,
    )
    state = {"env": env, "planner": planner}
    if learned:
        state.update(model=model, trainer=trainer, buffer=buffer)
    if run.restore(state):
        collector.reset()
    collector.init_random_frames = max(0, (cfg.init_random_steps if learned else 0) - run.env_steps)

    def on_batch(batch) -> dict:
        metrics = {}
        planning_s = timed_planner.lap()  # seconds per action in this batch
        if planning_s is not None:
            metrics["time/planning_s"] = planning_s
        if learned:
            buffer.extend(batch.reshape(-1))
            start = time.perf_counter()
            fit = trainer.fit(buffer)
            metrics.update({"model/final_train_loss": fit.train_loss[-1], "time/model_fit_s": time.perf_counter() - start})
        return metrics

    return run.loop(collector, state, on_batch)


def recipe(recipe_file: str):
    """``(train, main)`` of the recipe whose entry point is ``recipe_file``: ``train(cfg, cli_overrides)``
    for tests and scripts, ``main()`` the Hydra command line over that folder's config.yaml."""
    here = Path(recipe_file).resolve().parent

    def train_recipe(cfg: DictConfig, cli_overrides: list[str] = ()) -> RunResults:
        return train(apply_env_overrides(cfg, here, list(cli_overrides)), algorithm=here.name)

    @hydra.main(config_path=str(here), config_name="config", version_base=None)
    def main(cfg: DictConfig) -> None:
        train_recipe(cfg, HydraConfig.get().overrides.task)

    return train_recipe, main
