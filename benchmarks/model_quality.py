"""World-model quality on HalfCheetah: 1-step and 30-step open-loop prediction error, PE ensemble vs D net.

Data: 10 episodes of uniform random actions (10k transitions), then 10k transitions of a random-shooting
MPC policy (500 candidates x 10 steps, planned on a deterministic net fitted to the random data), all on
the suite's HalfCheetah. Models fitted on these 20k transitions with DynamicsTrainer (20% hold-out, early
stopping):
  PE: 5 probabilistic members, 4x200 swish, PETS weight decays, Gaussian NLL, bootstrap, predictions from
      the ensemble mean ("expectation") and from TS-inf with aleatoric sampling (20 particles averaged);
  D:  one deterministic 4x200 swish net, MSE.
Errors on fresh test episodes (one random, one MPC): mean squared error per observation dimension in units
of each dimension's variance (1.0 = predicting the mean), after 1 step and after 30 open-loop steps driven
by the recorded actions.

    python benchmarks/model_quality.py                # about 5 minutes on 2 CPU cores
    python benchmarks/model_quality.py --transitions 2000 --epochs 5    # a quick look
"""
from __future__ import annotations

import argparse
import time

import torch
from tensordict import TensorDict

from timing import markdown_table
from torchrl_mbrl.suite import imagined_env, make_env
from torchrl_mbrl.modules import EnsembleWorldModel
from torchrl_mbrl.trainers import DynamicsTrainer

PETS_DECAY = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)


def collect(env, steps: int, act) -> TensorDict:
    """``steps`` transitions of ``act(observation) -> action``, episodes back to back."""
    out, td = [], env.reset()
    for _ in range(steps):
        td["action"] = act(td["observation"])
        td = env.step(td)
        out.append(td.select("observation", "action", ("next", "observation"), ("next", "done")).clone())
        td = env.step_mdp(td)
        if td["done"].any():
            td = env.reset()
    return torch.stack(out)


def random_policy(generator):
    return lambda obs: torch.rand(6, generator=generator) * 2 - 1


def shooting_policy(model, generator, candidates=500, horizon=10):
    imagined = imagined_env(model, "HalfCheetah", autocast=True)

    @torch.no_grad()
    def act(obs):
        seqs = torch.rand(candidates, horizon, 6, generator=generator) * 2 - 1
        returns = imagined.imagine(obs.expand(candidates, obs.shape[-1]), seqs)
        return seqs[returns.argmax(), 0]

    return act


@torch.no_grad()
def open_loop_errors(model, episode: TensorDict, steps: int, scale: torch.Tensor) -> tuple[float, float]:
    """Normalised MSE after 1 and after ``steps`` open-loop steps, from every start of ``episode``."""
    obs, act, nxt = episode["observation"], episode["action"], episode["next", "observation"]
    starts = torch.arange(obs.shape[0] - steps)
    state = obs[starts]
    errors = []
    for t in range(steps):
        state = model.predict(state, act[starts + t])
        errors.append(((state - nxt[starts + t]).pow(2) / scale).mean().item())
    return errors[0], errors[-1]


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--transitions", type=int, default=10_000, help="random and again policy transitions")
    parser.add_argument("--epochs", type=int, default=100)
    parser.add_argument("--horizon", type=int, default=30)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args()
    torch.manual_seed(args.seed)
    g = torch.Generator().manual_seed(args.seed)
    env = make_env("HalfCheetah", seed=args.seed)
    t0 = time.perf_counter()
    random_data = collect(env, args.transitions, random_policy(g))
    planner_model = EnsembleWorldModel(17, 6, num_members=1)
    DynamicsTrainer(planner_model, epochs=args.epochs, seed=args.seed).fit(random_data)
    policy_data = collect(env, args.transitions, shooting_policy(planner_model, g))
    data = torch.cat([random_data, policy_data])
    test_env = make_env("HalfCheetah", seed=args.seed + 1000)
    tests = {"random": collect(test_env, 1000, random_policy(g)), "MPC": collect(test_env, 1000, shooting_policy(planner_model, g))}
    print(f"collected {data.shape[0]} training transitions in {time.perf_counter() - t0:.0f} s")

    models = {
        "PE (5 x 4x200, NLL), expectation": EnsembleWorldModel(
            17, 6, num_members=5, probabilistic=True, weight_decay=PETS_DECAY
        ),
        "D (1 x 4x200, MSE)": EnsembleWorldModel(17, 6, num_members=1),
    }
    for name, model in models.items():
        t = time.perf_counter()
        result = DynamicsTrainer(model, epochs=args.epochs, seed=args.seed).fit(data)
        print(f"{name}: {result.epochs} epochs in {time.perf_counter() - t:.0f} s, best val MSE {min(result.best_val_mse):.4f}")

    scale = data["next", "observation"].var(0).clamp_min(1e-8)
    rows = []
    pe = models["PE (5 x 4x200, NLL), expectation"]
    variants = [("PE (5 x 4x200, NLL), expectation", pe, "expectation", False)]
    variants.append(("PE, TS-inf + aleatoric, 20 particles averaged", pe, "fixed_model", True))
    variants.append(("D (1 x 4x200, MSE)", models["D (1 x 4x200, MSE)"], "expectation", False))
    for label, model, propagation, aleatoric in variants:
        model.propagation, model.sample_aleatoric = propagation, aleatoric
        row = [label]
        for episode in tests.values():
            if propagation == "fixed_model":  # 20 particles per start, averaged
                rep = TensorDict(
                    {k: v.unsqueeze(1).expand(v.shape[0], 20, *v.shape[1:]) for k, v in episode.items(True, True)},
                    batch_size=[episode.shape[0], 20],
                )

                one, many = _particle_errors(model, rep, args.horizon, scale)
            else:
                one, many = open_loop_errors(model, episode, args.horizon, scale)
            row += [f"{one:.4f}", f"{many:.3f}"]
        rows.append(row)
    header = ["model"] + [f"{kind} {h}" for kind in tests for h in ("1-step", f"{args.horizon}-step")]
    print("\nnormalised MSE on held-out HalfCheetah episodes (1.0 = predicting the mean)\n")
    print(markdown_table(header, rows))


@torch.no_grad()
def _particle_errors(model, episode: TensorDict, steps: int, scale: torch.Tensor) -> tuple[float, float]:
    """As ``open_loop_errors`` with 20 TS-inf particles per start whose predictions are averaged."""
    obs, act, nxt = episode["observation"], episode["action"], episode["next", "observation"]
    starts = torch.arange(obs.shape[0] - steps)
    state = obs[starts]
    members = model.assign_members(state.shape[:-1])
    errors = []
    for t in range(steps):
        state = model.predict(state, act[starts + t], members=members)
        errors.append(((state.mean(1) - nxt[starts + t][:, 0]).pow(2) / scale).mean().item())
    return errors[0], errors[-1]


if __name__ == "__main__":
    main()
