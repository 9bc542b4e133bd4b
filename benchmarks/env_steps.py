"""Env steps per second of the suite's TorchRL envs (and their Gymnasium form) against raw Gymnasium.

Each environment is stepped with uniform random actions, resetting when an episode ends, next to the
Gymnasium environment that steps the same MuJoCo model (or classic-control task), in the same run.

    python benchmarks/env_steps.py                      # all 18 envs, 1000 steps, 3 repeats
    python benchmarks/env_steps.py --envs HalfCheetah CartPole --steps 500
"""
from __future__ import annotations

import argparse
import warnings

import gymnasium
import numpy as np
import torch

from timing import markdown_table, median_seconds
from torchrl_mbrl.suite import ENV_NAMES, GYMNASIUM_IDS, make_env

NO_EXTRAS = {f"include_{k}_in_observation": False for k in ("cinert", "cvel", "qfrc_actuator", "cfrc_ext")}
# the Gymnasium environment stepping the same physics
RAW_GYMNASIUM = {
    "Pendulum": ("Pendulum-v1", {}),
    "InvertedPendulum": ("InvertedPendulum-v5", {}),
    "Acrobot": ("Acrobot-v1", {}),
    "CartPole": ("CartPole-v1", {}),
    "MountainCar": ("MountainCarContinuous-v0", {}),
    "Reacher": ("Reacher-v5", {}),
    "HalfCheetah": ("HalfCheetah-v5", {}),
    "Swimmer-v0": ("Swimmer-v5", {}),
    "Swimmer": ("Swimmer-v5", {}),
    "Ant": ("Ant-v5", {"include_cfrc_ext_in_observation": False}),
    "Ant-ET": ("Ant-v5", {"include_cfrc_ext_in_observation": False}),
    "Walker2D": ("Walker2d-v5", {"xml_file": "walker2d.xml"}),
    "Walker2D-ET": ("Walker2d-v5", {"xml_file": "walker2d.xml"}),
    "Hopper": ("Hopper-v5", {}),
    "Hopper-ET": ("Hopper-v5", {}),
    "SlimHumanoid": ("Humanoid-v5", NO_EXTRAS),
    "SlimHumanoid-ET": ("Humanoid-v5", NO_EXTRAS),
    "Humanoid-ET": ("Humanoid-v5", {}),
}


def gym_loop(env: gymnasium.Env, steps: int, seed: int):
    rng = np.random.default_rng(seed)
    actions = [env.action_space.sample() for _ in range(steps)]
    env.action_space.seed(seed)

    def run():
        env.reset(seed=int(rng.integers(1 << 31)))
        for a in actions:
            _, _, terminated, truncated, _ = env.step(a)
            if terminated or truncated:
                env.reset()

    return run


def torchrl_loop(env, steps: int, seed: int):
    gen = torch.Generator().manual_seed(seed)
    actions = torch.rand(steps, *env.action_spec.shape, generator=gen) * 2 - 1

    def run():
        td = env.reset()
        for a in actions:
            td["action"] = a
            _, td = env.step_and_maybe_reset(td)

    return run


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=list(ENV_NAMES), choices=ENV_NAMES, metavar="NAME")
    parser.add_argument("--steps", type=int, default=1000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    torch.set_num_threads(1)

    rows = []
    for name in args.envs:
        raw_id, raw_kwargs = RAW_GYMNASIUM[name]
        raw = gymnasium.make(raw_id, **raw_kwargs).unwrapped
        ours_gym = gymnasium.make(GYMNASIUM_IDS[name]).unwrapped
        ours = make_env(name, seed=args.seed)
        t_raw = median_seconds(gym_loop(raw, args.steps, args.seed), args.repeats)
        t_gym = median_seconds(gym_loop(ours_gym, args.steps, args.seed), args.repeats)
        t_ours = median_seconds(torchrl_loop(ours, args.steps, args.seed), args.repeats)
        sps = lambda t: args.steps / t  # noqa: E731
        rows.append(
            [name, raw_id, f"{sps(t_raw):,.0f}", f"{sps(t_ours):,.0f}", f"{t_raw / t_ours:.2f}", f"{sps(t_gym):,.0f}", f"{t_raw / t_gym:.2f}"]
        )
        print(f"{name}: raw {sps(t_raw):,.0f} steps/s, make_env {sps(t_ours):,.0f} ({t_raw / t_ours:.2f}x of raw)", flush=True)
    print()
    header = ["env", "raw Gymnasium", "raw steps/s", "make_env steps/s", "make_env / raw", "mbbl/ Gymnasium steps/s", "gym id / raw"]
    print(markdown_table(header, rows))


if __name__ == "__main__":
    main()
