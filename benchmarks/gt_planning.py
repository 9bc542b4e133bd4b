"""GT-CEM planning on the true simulator: planning calls/s and simulator env-steps/s against raw mujoco.rollout.

One call = MBBL's CEM (population 500, 50 elites, 5 iterations, horizon 30) on ImaginedEnv over
GroundTruthDynamics: population x horizon x iterations env-steps, each state rebuilt from its observation.
The raw baseline rolls the same number of env-steps (population states x horizon transitions, 5 times)
through one mujoco.rollout call each, with the same thread count and no observations built.

    python benchmarks/gt_planning.py                         # HalfCheetah
    python benchmarks/gt_planning.py --env Hopper --horizon 100
"""
from __future__ import annotations

import argparse
import os
import warnings

import mujoco
import numpy as np
import torch
from mujoco import rollout as mj_rollout
from tensordict import TensorDict

from timing import markdown_table, median_seconds
from torchrl_mbrl.suite import ground_truth_dynamics, imagined_env, make_env
from torchrl_mbrl.planners import CEMOptimizer, MPCPlanner


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="HalfCheetah")
    parser.add_argument("--population", type=int, default=500)
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--horizon", type=int, default=30)
    parser.add_argument("--threads", type=int, default=os.cpu_count())
    parser.add_argument("--repeats", type=int, default=3)
    args = parser.parse_args()
    warnings.filterwarnings("ignore")
    model = ground_truth_dynamics(args.env, num_threads=args.threads)
    planner = MPCPlanner(
        imagined_env(model, args.env), CEMOptimizer(population=args.population, num_elites=args.population // 10,
                                                   iterations=args.iterations, min_variance=0.0),
        horizon=args.horizon, warm_start=False, seed=0,
    )
    obs = make_env(args.env, seed=0).reset()["observation"]
    td = TensorDict(observation=obs, batch_size=[])

    sim = model.simulator
    m = sim.model
    qpos, qvel = sim.observation.state_from_obs(obs.double().numpy()[None])
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
    start = np.zeros((args.population, mujoco.mj_stateSize(m, full)))
    start[:, 1 : 1 + m.nq], start[:, 1 + m.nq : 1 + m.nq + m.nv] = qpos, qvel
    control = np.random.default_rng(0).uniform(-1, 1, (args.population, args.horizon * sim.frame_skip, m.nu))
    pool = mj_rollout.Rollout(nthread=args.threads)
    datas = [mujoco.MjData(m) for _ in range(args.threads)]

    def raw():
        for _ in range(args.iterations):
            pool.rollout(m, datas, start, control)

    t_raw, t_plan = [], []
    for _ in range(args.repeats):  # interleaved, so machine noise hits both alike
        t_raw.append(median_seconds(raw, 1))
        t_plan.append(median_seconds(lambda: planner(td.clone()), 1))
    t_raw, t_plan = float(np.median(t_raw)), float(np.median(t_plan))
    pool.close()
    steps = args.population * args.horizon * args.iterations
    print(f"{args.env}: population {args.population}, {args.iterations} iterations, horizon {args.horizon}, "
          f"{args.threads} threads, median of {args.repeats}\n")
    print(markdown_table(
        ["path", "s per call", "calls / s", "env-steps / s", "x raw env-steps/s"],
        [["raw mujoco.rollout (same env-steps)", f"{t_raw:.3f}", f"{1 / t_raw:.2f}", f"{steps / t_raw:,.0f}", "1.00"],
         ["GT-CEM planning call", f"{t_plan:.3f}", f"{1 / t_plan:.2f}", f"{steps / t_plan:,.0f}", f"{t_raw / t_plan:.2f}"]],
    ))


if __name__ == "__main__":
    main()
