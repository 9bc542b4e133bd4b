"""MB-MPO's meta-step (MAMLTRPOLoss): the vmapped adaptation and the second-order outer step, against the
same adaptation written as a Python loop over tasks.

Pre- and post-update batches of K tasks x R rollouts x H steps of a 32x32 tanh Gaussian policy on Pendulum
observations (MBBL's MB-MPO: K=20, R=20, H=200, i.e. 80k samples per batch).

    python benchmarks/maml_step.py                       # MBBL's sizes
    python benchmarks/maml_step.py --tasks 5 --rollouts 10 --threads 1   # the recipe's CPU test
"""
from __future__ import annotations

import argparse

import torch
from tensordict import TensorDict
from torch.func import functional_call
from torchrl.envs.utils import ExplorationType, set_exploration_type

from timing import markdown_table, median_seconds
from torchrl_mbrl.modules import gaussian_actor, gaussian_network
from torchrl_mbrl.objectives import MAMLTRPOLoss


def looped_adapt(actor, pre: TensorDict, inner_lr: float) -> list[dict[str, torch.Tensor]]:
    """The reference: one task at a time, autograd per task."""
    network = gaussian_network(actor)
    theta = {n: p for n, p in network.named_parameters()}
    out = []
    for k in range(pre.batch_size[0]):
        obs, act = pre["observation"][k].reshape(-1, 3), pre["action"][k].reshape(-1, 1)
        adv = pre["advantage"][k].reshape(-1)
        adv = (adv - adv.mean()) / (adv.std() + 1e-8)
        loc, scale = functional_call(network, theta, (obs,))
        log_prob = torch.distributions.Normal(loc, scale).log_prob(act).sum(-1)
        grads = torch.autograd.grad((log_prob * adv).mean(), list(theta.values()), create_graph=True)
        out.append({n: p + inner_lr * g for (n, p), g in zip(theta.items(), grads)})
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--tasks", type=int, default=20)
    parser.add_argument("--rollouts", type=int, default=20)
    parser.add_argument("--horizon", type=int, default=200)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    actor = gaussian_actor(3, 1, hidden_sizes=(32, 32))
    shape = (args.tasks, args.rollouts, args.horizon)

    def batch() -> TensorDict:
        td = TensorDict(observation=torch.randn(*shape, 3), batch_size=shape)
        with torch.no_grad(), set_exploration_type(ExplorationType.RANDOM):
            td = actor(td)
        td["advantage"] = td["action"].squeeze(-1) - td["observation"][..., 0]
        return td

    pre, post = batch(), batch()
    loss = MAMLTRPOLoss(actor, inner_lr=5e-4)
    vmapped = loss._adapted(loss.meta_parameters(), pre)
    for name, p in looped_adapt(actor, pre, 5e-4)[1].items():  # the same adaptation
        torch.testing.assert_close(vmapped[name][1], p, rtol=1e-4, atol=1e-6)
    saved = [p.detach().clone() for p in actor.parameters()]

    def outer_step():
        loss.update(pre, post)
        with torch.no_grad():  # back to the same start for every repetition
            for p, s in zip(actor.parameters(), saved):
                p.copy_(s)

    t_loop = median_seconds(lambda: looped_adapt(actor, pre, 5e-4), args.repeats)
    t_vmap = median_seconds(lambda: loss.adapt(pre), args.repeats)
    t_outer = median_seconds(outer_step, args.repeats)
    samples = args.tasks * args.rollouts * args.horizon
    print(f"{args.tasks} tasks x {args.rollouts} rollouts x H={args.horizon} ({samples:,} samples per batch), "
          f"32x32 tanh policy, {torch.get_num_threads()} threads, median of {args.repeats}\n")
    print(markdown_table(["step", "s", "x looped adaptation"], [
        ["adaptation, a Python loop over tasks", f"{t_loop:.3f}", "1.00"],
        ["adaptation, MAMLTRPOLoss.adapt (vmap)", f"{t_vmap:.3f}", f"{t_vmap / t_loop:.2f}"],
        ["outer step, MAMLTRPOLoss.update (second order, CG 10, line search)", f"{t_outer:.3f}", f"{t_outer / t_loop:.2f}"],
    ]))


if __name__ == "__main__":
    main()
