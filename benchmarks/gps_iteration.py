"""GPS's iteration by phase on one env: seconds for the cost expansion, the dynamics prior (EM) and fit, the policy
linearisation, the C-step's dual search (and per evaluation), the S-step, and the S-step against a bare loop of
the same Adam steps on plain tensors (no TensorDict, no LossModule): the ratio is the S-step's overhead.

    python benchmarks/gps_iteration.py                        # Pendulum, 5000 steps of the initial controller
    python benchmarks/gps_iteration.py --env Reacher --repeats 3 --threads 1

The samples come from the recipe's initial controller on the true env (one collection, reused by every
repeat); medians over ``--repeats``.
"""
from __future__ import annotations

import argparse
import statistics
import time
from pathlib import Path

import torch
import yaml
from tensordict.nn import TensorDictSequential
from torchrl.envs import InitTracker, StepCounter, TransformedEnv

from torchrl_mbrl.envs import RewardFunction
from torchrl_mbrl.modules import (
    DynamicsPrior, GuidedPolicyNetwork, LinearGaussianPolicy, PolicyPrior, SmoothedNoise, init_lqr_controller,
)
from torchrl_mbrl.planners import QuadraticCost, kl_constrained_lqr
from torchrl_mbrl.suite import env_spec, make_env
from torchrl_mbrl.trainers import GuidedPolicyTrainer

RECIPE = Path(__file__).resolve().parents[1] / "recipes" / "gps"


def initial_state(name: str, dim: int) -> torch.Tensor:
    """The state the recipe's initial controller holds: its ``env_overrides.yaml`` entry, else zeros."""
    table = yaml.safe_load((RECIPE / "env_overrides.yaml").read_text()) or {}
    return torch.tensor((table.get(name) or {}).get("init_state") or [0.0] * dim, dtype=torch.float64)


def collect(name: str, steps: int, seed: int):
    spec = env_spec(name)
    T, D, A = spec.horizon, spec.observation_dim, spec.action_dim
    env = TransformedEnv(make_env(name, seed=seed), StepCounter())
    env.append_transform(InitTracker())
    policy = TensorDictSequential(SmoothedNoise(T, A, generator=torch.Generator().manual_seed(seed)),
                                  LinearGaussianPolicy(init_lqr_controller(initial_state(name, D), A, T)))
    batch = env.rollout(steps, policy, break_when_any_done=False)
    X = batch["observation"].reshape(-1, T, D).double()
    U = batch["action"].reshape(-1, T, A).double()
    return spec, X, U


def bare_s_step(network, obs, target, precision, iterations, batch_size):
    optimizer = torch.optim.Adam(network.parameters(), lr=1e-3, weight_decay=0.005, foreach=True)
    order = torch.randperm(obs.shape[0])[: (obs.shape[0] // batch_size) * batch_size]
    obs, target, precision = obs[order], target[order], precision[order]
    usable = obs.shape[0]
    for i in range(iterations):
        s = (i * batch_size) % usable
        diff = target[s:s + batch_size] - network(obs[s:s + batch_size])
        loss = (diff.unsqueeze(-2) @ precision[s:s + batch_size] @ diff.unsqueeze(-1)).sum() / (2 * batch_size)
        optimizer.zero_grad(set_to_none=True)
        loss.backward()
        optimizer.step()


def timed(fn):
    start = time.perf_counter()
    out = fn()
    return time.perf_counter() - start, out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="Pendulum")
    parser.add_argument("--steps", type=int, default=5000)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    parser.add_argument("--policy-iterations", type=int, default=3000)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    spec, X, U = collect(args.env, args.steps, seed=0)
    T, D, A = spec.horizon, spec.observation_dim, spec.action_dim
    reward = RewardFunction(spec)
    rows = X.shape[0] * T
    phases: dict[str, list[float]] = {k: [] for k in ("cost expansion", "dynamics prior (EM)", "dynamics fit",
                                                      "policy linearisation", "C-step", "C-step per evaluation",
                                                      "S-step", "S-step, bare loop")}
    for _ in range(args.repeats):
        generator = torch.Generator().manual_seed(0)
        s, (cost, _) = timed(lambda: QuadraticCost.from_samples(reward, X, U))
        phases["cost expansion"].append(s)
        prior = DynamicsPrior(generator=generator)
        phases["dynamics prior (EM)"].append(timed(lambda: prior.update(X, U))[0])
        s, dynamics = timed(lambda: prior.fit(X, U))
        phases["dynamics fit"].append(s)
        network = GuidedPolicyNetwork(D, A)
        trainer = GuidedPolicyTrainer(network, iterations=args.policy_iterations, seed=0)
        controller = init_lqr_controller(initial_state(args.env, D), A, T)
        target = controller.mean(X).reshape(rows, A)
        precision = controller.precision.expand(X.shape[0], T, A, A).reshape(rows, A, A)
        obs = X.reshape(rows, D)
        phases["S-step"].append(timed(lambda: trainer.fit(obs, target, precision))[0])
        bare = GuidedPolicyNetwork(D, A)
        bare.set_whitening(obs)
        phases["S-step, bare loop"].append(timed(lambda: bare_s_step(bare, obs.float(), target.float(), precision.float(),
                                                                      args.policy_iterations, 25))[0])
        with torch.no_grad():
            mean = network(X).double()
        s, linearization = timed(lambda: PolicyPrior(generator=generator).fit(X, mean, network.covariance.double()))
        phases["policy linearisation"].append(s)
        s, result = timed(lambda: kl_constrained_lqr(dynamics, cost, linearization, 1.0 * T))
        phases["C-step"].append(s)
        phases["C-step per evaluation"].append(s / result.iterations)
    medians = {k: statistics.median(v) for k, v in phases.items()}
    print(f"{args.env}: {X.shape[0]} trajectories x {T} steps, {args.threads} thread(s), medians of {args.repeats}")
    print("| phase | seconds |\n|---|---|")
    for k, v in medians.items():
        print(f"| {k} | {v:.3f} |")
    print(f"S-step / bare loop: {medians['S-step'] / medians['S-step, bare loop']:.2f}")


if __name__ == "__main__":
    main()
