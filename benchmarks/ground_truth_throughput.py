"""Ground-truth model throughput: env-steps/s of GroundTruthDynamics against raw ``mujoco.rollout``.

Both advance the same start states (real reset states of the env) with the same uniform random actions
for H transitions on the same model and thread count. The raw baseline is one ``mujoco.rollout`` call over
all H x frame_skip physics steps, with no observations built; the ground-truth model is called once per
transition, rebuilding each state from its observation as MBBL did, as a planner uses it.

    python benchmarks/ground_truth_throughput.py                    # 500 states x 30 steps, 3 envs
    python benchmarks/ground_truth_throughput.py --envs Hopper --batch 100 --horizon 10 --threads 1
"""
from __future__ import annotations

import argparse
import os
import warnings

import mujoco
import numpy as np
import torch
from mujoco import rollout as mj_rollout

from timing import markdown_table, median_seconds
from torchrl_mbrl.suite import ENV_NAMES, ground_truth_dynamics, make_env


def start_states(name: str, batch: int, seed: int) -> torch.Tensor:
    env = make_env(name, seed=seed)
    return torch.stack([env.reset()["observation"] for _ in range(batch)])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--envs", nargs="+", default=["HalfCheetah", "Ant", "Humanoid-ET"], choices=ENV_NAMES)
    parser.add_argument("--batch", type=int, default=500)
    parser.add_argument("--horizon", type=int, default=30)
    parser.add_argument("--threads", type=int, default=os.cpu_count())
    parser.add_argument("--repeats", type=int, default=5)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")

    rows = []
    for name in args.envs:
        model = ground_truth_dynamics(name, num_threads=args.threads)
        sim = model.simulator
        if not hasattr(sim, "frame_skip"):
            raise SystemExit(f"{name} is not a MuJoCo environment; this benchmark compares against mujoco.rollout")
        obs0 = start_states(name, args.batch, args.seed)
        gen = torch.Generator().manual_seed(args.seed)
        actions = torch.rand(args.horizon, args.batch, model.definition.action_dim, generator=gen) * 2 - 1

        def ours():
            obs = obs0
            for a in actions:
                obs = model.predict(obs, a)

        # raw: the same start states and controls, one rollout call, no observations
        m = sim.model
        qpos, qvel = sim.observation.state_from_obs(obs0.double().numpy())
        full = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
        start = np.zeros((args.batch, mujoco.mj_stateSize(m, full)))
        start[:, 1 : 1 + m.nq], start[:, 1 + m.nq : 1 + m.nq + m.nv] = qpos, qvel
        control = np.repeat(actions.permute(1, 0, 2).double().numpy(), sim.frame_skip, axis=1)
        pool = mj_rollout.Rollout(nthread=args.threads)
        datas = [mujoco.MjData(m) for _ in range(args.threads)]

        def raw():
            pool.rollout(m, datas, start, control)

        steps = args.batch * args.horizon
        # interleave the two so that machine noise hits both alike
        t_raw, t_ours = [], []
        for _ in range(args.repeats):
            t_raw.append(median_seconds(raw, 1))
            t_ours.append(median_seconds(ours, 1))
        t_raw, t_ours = float(np.median(t_raw)), float(np.median(t_ours))
        pool.close()
        rows.append([name, args.threads, f"{steps / t_raw:,.0f}", f"{steps / t_ours:,.0f}", f"{t_raw / t_ours:.2f}"])
        print(f"{name}: raw {steps / t_raw:,.0f} env-steps/s, ground truth {steps / t_ours:,.0f} ({t_raw / t_ours:.2f} of raw)", flush=True)
    print()
    print(f"{args.batch} states x {args.horizon} steps, median of {args.repeats}\n")
    print(markdown_table(["env", "threads", "raw mujoco.rollout env-steps/s", "GroundTruthDynamics env-steps/s", "ratio"], rows))


if __name__ == "__main__":
    main()
