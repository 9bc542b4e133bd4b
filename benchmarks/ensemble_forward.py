"""Ensemble forward throughput: EnsembleMLP / EnsembleWorldModel.predict against bare batched matmuls.

Same shapes in the same run: K members x (in -> 200 -> 200 -> 200 -> 200 -> head) on N rows, HalfCheetah
sizes (in = 17 + 6, head = 2 x 17 for a Gaussian head). "bare bmm" chains torch.bmm on the same weights
with no bias, activation or head split: the matmul ceiling. GFLOP/s counts the matmuls only (2 x K x N x
sum of in x out). bf16 rows run only where bfloat16 matmuls are native
(CUDA, or a CPU with AVX512-BF16 or AMX); elsewhere they are emulated and tens of times slower than fp32.

    python benchmarks/ensemble_forward.py                 # K=5, N=10000, fp32 and bf16
    python benchmarks/ensemble_forward.py --rows 50000 --repeats 20
"""
from __future__ import annotations

import argparse

import torch

from timing import markdown_table, median_seconds
from torchrl_mbrl.envs.imagined import native_bfloat16
from torchrl_mbrl.modules import EnsembleWorldModel


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--members", type=int, default=5)
    parser.add_argument("--rows", type=int, default=10_000)
    parser.add_argument("--width", type=int, default=200)
    parser.add_argument("--depth", type=int, default=4)
    parser.add_argument("--repeats", type=int, default=10)
    parser.add_argument("--device", default="cuda" if torch.cuda.is_available() else "cpu")
    args = parser.parse_args()
    device = torch.device(args.device)
    torch.manual_seed(0)
    obs_dim, act_dim = 17, 6
    model = EnsembleWorldModel(
        obs_dim, act_dim, num_members=args.members, hidden_sizes=(args.width,) * args.depth, probabilistic=True
    ).to(device)
    k, n = args.members, args.rows
    sizes = [obs_dim + act_dim, *(args.width,) * args.depth, 2 * obs_dim]
    flops = 2 * k * n * sum(i * o for i, o in zip(sizes, sizes[1:]))
    x = torch.randn(k, n, sizes[0], device=device)
    obs = torch.randn(n, obs_dim, device=device)
    act = torch.rand(n, act_dim, device=device)

    def sync(y):
        if device.type == "cuda":
            torch.cuda.synchronize()
        return y

    rows = []
    with torch.no_grad():
        precisions = ("fp32", "bf16") if native_bfloat16(device) else ("fp32",)
        if len(precisions) == 1:
            print(f"no native bfloat16 matmuls on this {device.type}: bf16 rows skipped")
        for precision in precisions:
            bf16 = precision == "bf16"
            weights = [layer.weight.detach() for layer in model.net.layers]
            if bf16:
                weights = [w.bfloat16() for w in weights]
            xb = x.bfloat16() if bf16 else x

            def bare():
                h = xb
                for w in weights:
                    h = torch.bmm(h, w)
                return sync(h)

            def ensemble_mlp():
                with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                    return sync(model.net(x))

            model.propagation = "fixed_model"

            def predict():
                with torch.autocast(device.type, dtype=torch.bfloat16, enabled=bf16):
                    return sync(model.predict(obs, act))

            timings = {
                "bare bmm chain": median_seconds(bare, args.repeats),
                "EnsembleMLP forward (K x N rows)": median_seconds(ensemble_mlp, args.repeats),
                "EnsembleWorldModel.predict (fixed_model, N rows)": median_seconds(predict, args.repeats),
            }
            base = timings["bare bmm chain"]
            for name, t in timings.items():
                # predict runs each of the N rows through one member: K times fewer FLOPs
                f = flops / k if "predict" in name else flops
                rows.append([precision, name, f"{t * 1e3:.2f}", f"{f / t / 1e9:.1f}", f"{(f / t) / (flops / base):.2f}"])
    print(f"K={k}, N={n}, {args.depth}x{args.width}, {device}, median of {args.repeats}\n")
    print(markdown_table(["precision", "path", "ms", "GFLOP/s", "fraction of bare bmm GFLOP/s"], rows))


if __name__ == "__main__":
    main()
