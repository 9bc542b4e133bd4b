"""PILCO's iteration by phase: the GP fit's cost per L-BFGS evaluation (the bound and its gradient) at growing data
sizes, one moment-matching rollout of the expected return (forward and backward) over the planning horizon, and
the projected seconds per iteration (up to 1000 fit iterations, up to 50 policy iterations); at the recipe's
settings and at a CPU setting.

    python benchmarks/pilco_iteration.py                          # MountainCar, 1 thread
    python benchmarks/pilco_iteration.py --env CartPole --sizes 1000 5000 20000

The transitions are random-action steps of the true env; medians over ``--repeats``.
"""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import torch
from tensordict import TensorDict

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "recipes" / "pilco"))
sys.path.insert(0, str(Path(__file__).resolve().parent))
from pilco import initial_state_distribution, rbf_controller  # noqa: E402
from timing import markdown_table, median_seconds  # noqa: E402

from torchrl_mbrl.envs import RewardFunction  # noqa: E402
from torchrl_mbrl.modules import SparseGPWorldModel  # noqa: E402
from torchrl_mbrl.objectives import PILCOLoss  # noqa: E402
from torchrl_mbrl.suite import env_spec, make_env  # noqa: E402

SETTINGS = {"recipe (MBBL's)": dict(num_inducing=200, num_basis=50, horizon=100, fit_iterations=1000, policy_iterations=50),
            "CPU cut": dict(num_inducing=100, num_basis=20, horizon=50, fit_iterations=300, policy_iterations=20)}


def random_transitions(name: str, steps: int) -> TensorDict:
    env = make_env(name, seed=0)
    return env.rollout(steps, break_when_any_done=False).reshape(-1)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--env", default="MountainCar")
    parser.add_argument("--sizes", type=int, nargs="+", default=[1000, 5000, 20000])
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=1)
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    spec = env_spec(args.env)
    data = random_transitions(args.env, max(args.sizes))
    mean, cov = initial_state_distribution(args.env, 1000, seed=1)
    start = TensorDict(observation_mean=mean, observation_cov=cov)
    rows = []
    for label, s in SETTINGS.items():
        horizon = min(s["horizon"], spec.horizon)
        model = SparseGPWorldModel(spec.observation_dim, spec.action_dim, num_inducing=s["num_inducing"], curb=True)
        model.fit(data[: max(args.sizes)], iterations=20)  # hyperparameters in a realistic range
        for n in args.sizes:
            rows_n = data[:n]
            x = torch.cat([rows_n["observation"], rows_n["action"]], -1).double()
            y = (rows_n["next", "observation"] - rows_n["observation"]).double()

            def evaluation():
                model.gp.zero_grad()
                (-model.gp.elbo(x, y)).backward()

            per_eval = median_seconds(evaluation, args.repeats)
            rows.append([label, f"fit, N = {n}", f"{1e3 * per_eval:.1f} ms", f"{per_eval * s['fit_iterations']:.1f} s"])
        model.gp.update_posterior(x, y)
        loss = PILCOLoss(model, rbf_controller(spec.observation_dim, spec.action_dim, s["num_basis"]),
                         RewardFunction(spec), horizon=horizon)

        def rollout():
            loss.controller.zero_grad()
            loss(start)["loss_policy"].backward()

        per_rollout = median_seconds(rollout, args.repeats)
        rows.append([label, f"expected return over {horizon} steps (forward + backward)", f"{1e3 * per_rollout:.1f} ms",
                     f"{per_rollout * s['policy_iterations'] * 1.25:.1f} s"])
    print(f"{args.env}: {args.threads} thread(s), medians of {args.repeats}; the last column is one phase of an "
          "iteration at its most iterations (policy search: 1.25 evaluations per L-BFGS iteration)")
    print(markdown_table(["setting", "phase", "per evaluation", "per iteration"], rows))


if __name__ == "__main__":
    main()
