"""GT-CEM planning on the true simulator: planning calls/s and simulator env-steps/s against raw mujoco.rollout.

One call = MBBL's CEM (population 500, 50 elites, 5 iterations, horizon 30) on ModelEnv over
GroundTruthDynamics: population x horizon x iterations env-steps, each state rebuilt from its observation.
The raw baselines roll the very action sequences the planner evaluated in one recorded call (contact-rich
physics costs depend on the actions, so other actions would time other work), with the same thread count
and no observations built; every timed planning call is re-seeded, so it evaluates those sequences again:
  * "raw mujoco.rollout": one call per CEM iteration over population x horizon x frame_skip physics steps,
    the simulator's warm start carried through each sequence;
  * "raw, restarted per transition": one call per imagined step of frame_skip physics steps from the
    previous step's qpos/qvel with the warm start zeroed, which is what a model rebuilding each state from
    an observation must do (MBBL's protocol), so the gap to the first row that this one shows is physics,
    not overhead.
The last two rows plan with ``GroundTruthDynamics(protocol="whole_sequence")``: the state rebuilt from the
start observation once and each candidate simulated through in one call, the raw baseline's call pattern. Its
physics differs from the per-transition protocol's (the warm start), so its CEM evaluates other sequences;
its raw baseline rolls those.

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
    sequence_planner = MPCPlanner(
        imagined_env(ground_truth_dynamics(args.env, num_threads=args.threads, protocol="whole_sequence"), args.env),
        CEMOptimizer(population=args.population, num_elites=args.population // 10, iterations=args.iterations,
                     min_variance=0.0),
        horizon=args.horizon, warm_start=False, seed=0,
    )
    obs = make_env(args.env, seed=0).reset()["observation"]
    td = TensorDict(observation=obs, batch_size=[])

    sim = model.simulator
    m = sim.model

    def plan(planner):
        planner.generator.manual_seed(0)  # every call the same: it evaluates the recorded sequences again
        return planner(td.clone())

    def evaluated_controls(planner):
        """The candidate sequences of one call, as the planner scored them, as physics-step controls."""
        evaluated = []
        score = planner._returns
        planner._returns = lambda observation, candidates: evaluated.append(candidates.clone()) or score(observation, candidates)
        plan(planner)
        planner._returns = score
        return [np.repeat(c.reshape(-1, args.horizon, m.nu).double().numpy(), sim.frame_skip, axis=1) for c in evaluated]

    qpos, qvel = sim.observation.state_from_obs(obs.double().numpy()[None])
    full = mujoco.mjtState.mjSTATE_FULLPHYSICS.value
    start = np.zeros((args.population, mujoco.mj_stateSize(m, full)))
    start[:, 1 : 1 + m.nq], start[:, 1 + m.nq : 1 + m.nq + m.nv] = qpos, qvel
    physics, sequence_physics = evaluated_controls(planner), evaluated_controls(sequence_planner)
    pool = mj_rollout.Rollout(nthread=args.threads)
    datas = [mujoco.MjData(m) for _ in range(args.threads)]

    def raw(physics=physics):
        for control in physics:
            pool.rollout(m, datas, start[: len(control)], control)

    def raw_restarted():
        for control in physics:
            state = start[: len(control)]
            for t in range(args.horizon):
                states, _ = pool.rollout(m, datas, state, control[:, t * sim.frame_skip : (t + 1) * sim.frame_skip])
                state = np.zeros_like(state)  # qpos and qvel kept, warm start and the rest zeroed
                state[:, 1 : 1 + m.nq + m.nv] = states[:, -1, 1 : 1 + m.nq + m.nv]

    t_raw, t_restarted, t_plan, t_raw_sequence, t_sequence = [], [], [], [], []
    for _ in range(args.repeats):  # interleaved, so machine noise hits all alike
        t_raw.append(median_seconds(raw, 1))
        t_restarted.append(median_seconds(raw_restarted, 1))
        t_plan.append(median_seconds(lambda: plan(planner), 1))
        t_raw_sequence.append(median_seconds(lambda: raw(sequence_physics), 1))
        t_sequence.append(median_seconds(lambda: plan(sequence_planner), 1))
    t_raw, t_restarted, t_plan, t_raw_sequence, t_sequence = (
        float(np.median(t)) for t in (t_raw, t_restarted, t_plan, t_raw_sequence, t_sequence))
    pool.close()
    steps = args.population * args.horizon * args.iterations
    print(f"{args.env}: population {args.population}, {args.iterations} iterations, horizon {args.horizon}, "
          f"{args.threads} threads, median of {args.repeats}\n")
    row = lambda name, t, raw, restarted: [  # noqa: E731
        name, f"{t:.3f}", f"{1 / t:.2f}", f"{steps / t:,.0f}", f"{raw / t:.2f}", "-" if restarted is None else f"{restarted / t:.2f}"]
    print(markdown_table(
        ["path", "s per call", "calls / s", "env-steps / s", "x raw env-steps/s", "x restarted env-steps/s"],
        [row("raw mujoco.rollout (the evaluated sequences)", t_raw, t_raw, t_restarted),
         row("raw, restarted per transition", t_restarted, t_raw, t_restarted),
         row("GT-CEM planning call", t_plan, t_raw, t_restarted),
         row("raw mujoco.rollout (the whole_sequence planner's sequences)", t_raw_sequence, t_raw_sequence, None),
         row("GT-CEM planning call, protocol=whole_sequence", t_sequence, t_raw_sequence, None)],
    ))

if __name__ == "__main__":
    main()
