"""Model fitting: DynamicsTrainer minibatch steps per second against a bare training loop of the same model.

PETS's fit (the PETS recipe's defaults): a 5-member probabilistic ensemble 4x200 swish on HalfCheetah sizes
(17 + 6 -> 17), batch 32 rows per member, bootstrap resamples, no hold-out, Gaussian NLL with the log-variance
bound penalty and per-layer weight decay, Adam at 1e-3, ``epochs`` epochs over ``--rows`` transitions.
Rows in the same run, interleaved:
  * ``DynamicsTrainer.fit`` with its default optimiser, and with each Adam implementation passed in
    (``foreach`` and ``fused``): the optimiser setting the recipes can choose;
  * a bare loop of the same math on the same model: inputs and targets whitened once into plain tensors,
    a gather per minibatch, ``model.net`` forward, the loss written out, fused Adam, no TensorDict, no
    per-step logging, no sync.
Each row reports optimiser steps per second (median of ``--repeats`` fits) and its fraction of the bare loop's.

    python benchmarks/dynamics_fit.py                          # 20k rows x 2 epochs, about 2 minutes
    python benchmarks/dynamics_fit.py --rows 5000 --batch 256 --threads 1
"""
from __future__ import annotations

import argparse

import torch
from tensordict import TensorDict

from timing import markdown_table, median_seconds
from torchrl_mbrl.modules import EnsembleWorldModel
from torchrl_mbrl.trainers import DynamicsTrainer

OBS, ACT = 17, 6
PETS_DECAY = (2.5e-5, 5e-5, 7.5e-5, 7.5e-5, 1e-4)  # PETS's HalfCheetah per-layer weight decay


def make_model(seed: int = 0) -> EnsembleWorldModel:
    torch.manual_seed(seed)
    return EnsembleWorldModel(OBS, ACT, num_members=5, probabilistic=True, weight_decay=PETS_DECAY)


def bare_fit(model: EnsembleWorldModel, data: TensorDict, batch: int, epochs: int, optimizer) -> int:
    """The floor: the same loss and updates with nothing around them. Returns the optimiser steps taken."""
    obs, act, nxt = data["observation"], data["action"], data["next", "observation"]
    model.fit_normalizers(obs, act, nxt)
    x = model.normalized_input(obs, act)
    y = model.normalized_target(obs, nxt)
    k, n = model.num_members, x.shape[0]
    rows = torch.randint(n, (k, n))  # bootstrap resample per member
    net, steps = model.net, 0
    for _ in range(epochs):
        order = rows.gather(1, torch.argsort(torch.rand(k, n), dim=1))
        for start in range(0, n, batch):
            idx = order[:, start : start + batch]
            mean, logvar = net(x[idx])
            nll = ((mean - y[idx]).pow(2) * torch.exp(-logvar) + logvar).mean(dim=(-2, -1)).sum()
            loss = nll + net.weight_decay_loss() + 0.01 * net.logvar_bound_loss()
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            steps += 1
    return steps


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--rows", type=int, default=20_000)
    parser.add_argument("--batch", type=int, default=32)
    parser.add_argument("--epochs", type=int, default=2)
    parser.add_argument("--repeats", type=int, default=3)
    parser.add_argument("--threads", type=int, default=None)
    args = parser.parse_args()
    if args.threads:
        torch.set_num_threads(args.threads)
    g = torch.Generator().manual_seed(0)
    obs = torch.randn(args.rows, OBS, generator=g)
    act = torch.rand(args.rows, ACT, generator=g) * 2 - 1
    data = TensorDict(observation=obs, action=act, batch_size=[args.rows])
    data["next", "observation"] = obs + 0.1 * torch.tanh(obs) + 0.05 * act.sum(-1, keepdim=True)
    steps = args.epochs * -(-args.rows // args.batch)

    def trainer_row(adam: dict | None):
        model = make_model()
        optimizer = None if adam is None else torch.optim.Adam(model.parameters(), lr=1e-3, **adam)
        trainer = DynamicsTrainer(model, optimizer=optimizer, batch_size=args.batch, epochs=args.epochs,
                                  holdout_ratio=0.0, seed=0)
        return lambda: trainer.fit(data)

    def bare_row():
        model = make_model()
        optimizer = torch.optim.Adam(model.parameters(), lr=1e-3, fused=True)
        return lambda: bare_fit(model, data, args.batch, args.epochs, optimizer)

    rows = {
        "bare loop (plain tensors, fused Adam)": bare_row(),
        "DynamicsTrainer, default optimiser": trainer_row(None),
        "DynamicsTrainer, Adam(foreach=True)": trainer_row({"foreach": True}),
        "DynamicsTrainer, Adam(fused=True)": trainer_row({"fused": True}),
    }
    timings = {name: [] for name in rows}
    for fit in rows.values():  # warm-up
        fit()
    for _ in range(args.repeats):  # interleaved, so drifts in machine load hit every row alike
        for name, fit in rows.items():
            timings[name].append(median_seconds(fit, 1, warmup=0))
    table = []
    medians = {name: sorted(t)[len(t) // 2] for name, t in timings.items()}
    base = steps / medians["bare loop (plain tensors, fused Adam)"]
    for name, t in medians.items():
        table.append([name, f"{steps / t:.0f}", f"{steps / t / base:.2f}"])
    print(f"{args.rows} rows, batch {args.batch} per member, {args.epochs} epochs ({steps} steps), 5 x 4x200 PE, "
          f"{torch.get_num_threads()} threads, median of {args.repeats}\n")
    print(markdown_table(["fit", "steps/s", "x bare loop"], table))


if __name__ == "__main__":
    main()
