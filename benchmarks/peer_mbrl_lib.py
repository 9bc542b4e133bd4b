"""One PETS-CEM planning call: mbrl-lib 0.2.0's planner against ours, side by side in one run.

The setting is PETS's HalfCheetah: a 5-member probabilistic ensemble (GaussianMLP) of 4 hidden layers x 200,
SiLU, observation 17 + action 6 -> delta 17, normalised inputs; TS-inf propagation ("fixed_model") with
aleatoric sampling, 20 particles per candidate, every particle evaluated; CEM with population 500, 50
elites, 5 iterations, alpha 0.1, horizon 30; HalfCheetah's analytic reward, no termination.

mbrl-lib's side is built the way ``mbrl/algorithms/pets.py`` builds it, with mbrl-lib's own functions
(``create_one_dim_tr_model``, ``ModelEnv``, ``create_trajectory_optim_agent_for_model``) on hydra/omegaconf
configs written here; one planning call is ``agent.act(obs)``. It lives in its own venv (its pins do not fit
ours) and runs in a subprocess, this file re-invoked with ``--mbrl-lib-worker``, which prints its per-call
seconds as JSON. The two sides alternate: for each repeat, one worker run (a warm-up call, then ``--calls``
timed calls), then the same number of calls of ours (fp32, and bf16 autocast where bf16 matmuls are fast:
CUDA, or a CPU with AVX512-BF16 or AMX). Both processes use the same thread count. The table gives the
median and min-max over all timed calls, and mbrl-lib's median over ours.

What differs between the two beyond the code (read from mbrl-lib v0.2.0):
  * CEM samples: mbrl-lib redraws out-of-2-std values until none is left (a host sync per round), ours
    uses the inverse CDF; mbrl-lib's elite variance is unbiased (n - 1), ours is not.
  * TS-inf: mbrl-lib draws a random permutation of all rows per evaluation (each member gets the same
    number of rows, not each candidate) and gathers and scatters the rows through it at every step; ours
    assigns each candidate's particles to the members round-robin.
  * reward: mbrl-lib's ``halfcheetah`` reads the next observation's index 0 (its own HalfCheetah puts the
    forward velocity there), ours the start observation's index 8 (as MBBL); the cost is the same.
  * mbrl-lib normalises inputs in float64 (``normalize_double_precision``), ours in float32; ours also has a
    target normaliser.
  * per step mbrl-lib also repeats the actions over the particles (``repeat_interleave``), builds the
    no-termination flags on the host and moves them to the device, and masks rewards with them; per
    evaluation it tiles the start state in numpy.
  * left out of mbrl-lib's HalfCheetah config, to keep the setting the same: its 7 members with 5 elites,
    population 400 / elite ratio 0.16 / alpha 0.12, its default propagation ``random_model`` (TS-1, its
    config; PETS's TS-inf is "fixed_model"), and what is written for its own 18-dim HalfCheetah
    observation: the preprocessing ``obs_process_fn`` (which also imports MuJoCo's env module) and
    ``no_delta_list: [0]`` (the velocity predicted outright, not as a delta).
  * hydra: the configs set ``_recursive_: False`` where they nest a ``_target_``, hydra 1.0's behaviour
    (which mbrl-lib 0.2.0 pins and was written for; hydra 1.3 would instantiate the nested configs first).

Setup (once; creates ``benchmarks/.mbrl-lib-venv``, about 1 minute, needs the package index)::

    python benchmarks/peer_mbrl_lib.py --setup

which runs ``python3 -m venv``, ``pip install torch==2.13.0``, ``pip install --no-deps mbrl==0.2.0`` and
``pip install "numpy<2" omegaconf==2.3.0 hydra-core==1.3.2 gymnasium==0.26.3 tqdm termcolor`` (mbrl-lib's
pins, hydra-core 1.0.3 and omegaconf 2.0, do not install on Python 3.11; the rest of its requirements,
tensorboard, matplotlib, jupyter..., are not on the import chain of the planner). Then::

    python benchmarks/peer_mbrl_lib.py                 # about 5 minutes at 1 thread on a 2-core AVX2 CPU
    python benchmarks/peer_mbrl_lib.py --population 50 --particles 5 --horizon 5 --iterations 2 --repeats 2 --threads 1

Not part of the test suite (pytest collects ``tests`` and ``torchrl_mbrl`` only).
"""
from __future__ import annotations

import argparse
import json
import os
import shlex
import statistics
import subprocess
import sys
from pathlib import Path

from timing import markdown_table, median_seconds

OBS, ACT = 17, 6
HERE = Path(__file__).resolve().parent
DEFAULT_VENV = HERE / ".mbrl-lib-venv"
SETUP_STEPS = (
    ["-m", "venv"],
    ["pip", "install", "torch==2.13.0"],  # pinned: an unpinned torch pulls the CUDA wheels
    ["pip", "install", "--no-deps", "mbrl==0.2.0"],
    ["pip", "install", "numpy<2", "omegaconf==2.3.0", "hydra-core==1.3.2", "gymnasium==0.26.3", "tqdm", "termcolor"],
)


def setup(venv: Path) -> None:
    for step in SETUP_STEPS:
        cmd = ["python3", *step, str(venv)] if step[0] == "-m" else [str(venv / "bin" / step[0]), *step[1:]]
        print("+", shlex.join(cmd), flush=True)
        subprocess.run(cmd, check=True)
    # pip warns that mbrl's own pins are unmet: expected, see the docstring
    again = "" if venv == DEFAULT_VENV else f" --venv {shlex.quote(str(venv))}"
    print(f"\nmbrl-lib venv ready at {venv}; now run: python {sys.argv[0]}{again}")


def timed_calls(fn, calls: int) -> list[float]:
    """Seconds of each of ``calls`` calls (the caller warms up)."""
    return [median_seconds(fn, 1, warmup=0) for _ in range(calls)]


# ---- mbrl-lib's side (runs in its venv) ---------------------------------------------------------------
def mbrl_lib_worker(args: argparse.Namespace) -> None:
    import gymnasium as gym
    import numpy as np
    import omegaconf
    import torch

    import mbrl
    import mbrl.models
    import mbrl.planning
    import mbrl.types
    import mbrl.util.common
    from mbrl.env import reward_fns, termination_fns

    torch.set_num_threads(args.threads)
    torch.manual_seed(0)
    device = "cuda:0" if args.device == "cuda" else "cpu"
    # "_recursive_": False where a config holds another _target_: hydra 1.0, which mbrl-lib 0.2.0 pins, did
    # not instantiate nested configs; hydra >= 1.1 does, and mbrl-lib's constructors want them as configs
    cfg = omegaconf.OmegaConf.create({
        "device": device,
        "dynamics_model": {  # conf/dynamics_model/gaussian_mlp_ensemble.yaml, at our member count and propagation
            "_target_": "mbrl.models.GaussianMLP", "_recursive_": False, "device": device, "num_layers": 4,
            "in_size": "???", "out_size": "???", "ensemble_size": 5, "hid_size": 200, "deterministic": False,
            "propagation_method": "fixed_model", "learn_logvar_bounds": False,
            "activation_fn_cfg": {"_target_": "torch.nn.SiLU"},
        },
        "algorithm": {  # conf/algorithm/pets.yaml
            "agent": {
                "_target_": "mbrl.planning.TrajectoryOptimizerAgent", "_recursive_": False,
                "action_lb": "???", "action_ub": "???", "planning_horizon": args.horizon,
                "optimizer_cfg": "${action_optimizer}", "replan_freq": 1, "verbose": False,
            },
            "normalize": True, "normalize_double_precision": True, "target_is_delta": True,
            "learned_rewards": False, "num_particles": args.particles,
        },
        "action_optimizer": {  # conf/action_optimizer/cem.yaml
            "_target_": "mbrl.planning.CEMOptimizer", "num_iterations": args.iterations,
            # (elites - 0.5) / population: mbrl-lib takes ceil(population * ratio), which float error in
            # elites / population could push one elite up
            "elite_ratio": (args.elites - 0.5) / args.population, "population_size": args.population,
            "alpha": 0.1, "lower_bound": "???", "upper_bound": "???", "return_mean_elites": True,
            "device": device, "clipped_normal": False,
        },
        "overrides": {"num_elites": 5, "learned_rewards": False},  # all 5 members elite: no subset taken
    })
    # ModelEnv reads only the spaces of the real env: HalfCheetah's, without MuJoCo
    env = argparse.Namespace(
        observation_space=gym.spaces.Box(-np.inf, np.inf, (OBS,), np.float64),
        action_space=gym.spaces.Box(-1.0, 1.0, (ACT,), np.float32),
    )
    dynamics_model = mbrl.util.common.create_one_dim_tr_model(cfg, env.observation_space.shape, env.action_space.shape)
    # float64 data, as pets.py's replay buffer holds with normalize_double_precision (the stats keep its dtype)
    rng = np.random.default_rng(0)
    n = 1000
    obs_data = rng.standard_normal((n, OBS))
    dynamics_model.update_normalizer(mbrl.types.TransitionBatch(
        obs_data, rng.uniform(-1, 1, (n, ACT)), obs_data + 0.1 * rng.standard_normal((n, OBS)),
        np.zeros(n), np.zeros(n, bool), np.zeros(n, bool),
    ))
    generator = torch.Generator(device=device)
    generator.manual_seed(0)
    model_env = mbrl.models.ModelEnv(
        env, dynamics_model, termination_fns.no_termination, reward_fns.halfcheetah, generator=generator
    )
    agent = mbrl.planning.create_trajectory_optim_agent_for_model(
        model_env, cfg.algorithm.agent, num_particles=cfg.algorithm.num_particles
    )
    elite_num = int(agent.optimizer.optimizer.elite_num)
    if elite_num != args.elites:
        raise SystemExit(f"mbrl-lib's CEM took {elite_num} elites, not {args.elites}")
    obs = torch.randn(OBS).numpy()

    def call():
        agent.reset()  # drop the warm start, as ours with warm_start=False (a (H, A) copy)
        agent.act(obs)  # returns numpy: the device work is done

    call()
    seconds = timed_calls(call, args.calls)
    print(json.dumps({"seconds": seconds, "mbrl": mbrl.__version__, "torch": torch.__version__,
                      "threads": torch.get_num_threads(), "elites": elite_num}))


def run_worker(args: argparse.Namespace, python: Path) -> dict:
    cmd = [str(python), str(Path(__file__).resolve()), "--mbrl-lib-worker"]
    for name in ("population", "elites", "iterations", "horizon", "particles", "threads", "calls", "device"):
        cmd += [f"--{name}", str(getattr(args, name))]
    env = dict(os.environ, OMP_NUM_THREADS=str(args.threads))
    done = subprocess.run(cmd, env=env, capture_output=True, text=True)
    if done.returncode:
        sys.exit(f"the mbrl-lib worker failed ({done.returncode}):\n{done.stderr[-4000:]}")
    return json.loads(done.stdout.strip().splitlines()[-1])


# ---- ours ------------------------------------------------------------------------------------------------
def bf16_is_fast(device: str) -> tuple[bool, str]:
    import torch

    if device == "cuda":
        return True, ""
    if torch.cpu._is_avx512_bf16_supported() or torch.cpu._is_amx_tile_supported():
        return True, ""
    return False, ("no bf16 row: this CPU has neither AVX512-BF16 nor AMX, and without them bf16 matmuls are many "
                   "times slower than fp32")


def build_ours(args: argparse.Namespace, autocast: bool):
    import torch
    from tensordict import TensorDict

    from torchrl_mbrl.modules import EnsembleWorldModel
    from torchrl_mbrl.planners import CEMOptimizer, MPCPlanner
    from torchrl_mbrl.suite import imagined_env

    torch.manual_seed(0)
    model = EnsembleWorldModel(OBS, ACT, num_members=5, probabilistic=True, propagation="fixed_model", sample_aleatoric=True)
    model.fit_normalizers(torch.randn(1000, OBS), torch.rand(1000, ACT) * 2 - 1, torch.randn(1000, OBS) * 0.1)
    model.to(args.device)
    env = imagined_env(model, "HalfCheetah", autocast=autocast)
    cem = CEMOptimizer(population=args.population, num_elites=args.elites, iterations=args.iterations)
    planner = MPCPlanner(env, cem, horizon=args.horizon, num_particles=args.particles, warm_start=False)
    td = TensorDict(observation=torch.randn(OBS, device=args.device), batch_size=[], device=args.device)
    sync = torch.cuda.synchronize if args.device == "cuda" else (lambda: None)

    def call():
        with torch.no_grad():
            planner(td.clone())
        sync()

    return call


# ---- driver ----------------------------------------------------------------------------------------------
def parse_args() -> argparse.Namespace:
    parser = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    parser.add_argument("--population", type=int, default=500)
    parser.add_argument("--elites", type=int, default=None, help="default: population // 10 (50)")
    parser.add_argument("--iterations", type=int, default=5)
    parser.add_argument("--horizon", type=int, default=30)
    parser.add_argument("--particles", type=int, default=20)
    parser.add_argument("--repeats", type=int, default=3, help="worker runs, each followed by ours")
    parser.add_argument("--calls", type=int, default=3, help="timed calls per side per repeat")
    parser.add_argument("--threads", type=int, default=None, help="default: torch's default here")
    parser.add_argument("--device", choices=("cpu", "cuda"), default="cpu")
    parser.add_argument("--setup", action="store_true", help="create the mbrl-lib venv and exit")
    parser.add_argument("--venv", type=Path, default=DEFAULT_VENV)
    parser.add_argument("--mbrl-lib-worker", action="store_true", help=argparse.SUPPRESS)
    args = parser.parse_args()
    if min(args.repeats, args.calls, args.population, args.particles, args.horizon, args.iterations) < 1:
        parser.error("repeats, calls, population, particles, horizon and iterations must be >= 1")
    if args.elites is None:
        args.elites = max(1, args.population // 10)
    return args


def main() -> None:
    args = parse_args()
    if args.mbrl_lib_worker:
        return mbrl_lib_worker(args)
    if args.setup:
        return setup(args.venv)
    python = args.venv / "bin" / "python"
    if not python.exists():
        sys.exit(f"no mbrl-lib venv at {args.venv}: run with --setup first (python {sys.argv[0]} --setup)")

    import torch

    if args.threads is None:
        args.threads = torch.get_num_threads()
    torch.set_num_threads(args.threads)
    fast, why_not = bf16_is_fast(args.device)
    ours = {"ours fp32": build_ours(args, autocast=False)}
    if fast:
        ours["ours bf16 autocast"] = build_ours(args, autocast=True)
    for call in ours.values():
        call()  # warm-up
    times: dict[str, list[float]] = {"mbrl-lib 0.2.0": [], **{name: [] for name in ours}}
    info = {}
    for r in range(args.repeats):  # ABAB: each worker run, then ours
        info = run_worker(args, python)
        times["mbrl-lib 0.2.0"] += info["seconds"]
        for name, call in ours.items():
            times[name] += timed_calls(call, args.calls)
        so_far = ", ".join(f"{k} {statistics.median(v):.3f} s" for k, v in times.items())
        print(f"repeat {r + 1}/{args.repeats}: {so_far}", flush=True)

    ref = statistics.median(times["mbrl-lib 0.2.0"])
    rows = []
    for name, t in times.items():
        med = statistics.median(t)
        ratio = "reference" if name.startswith("mbrl-lib") else f"{ref / med:.2f}"
        rows.append([name, f"{med:.3f}", f"{min(t):.3f}-{max(t):.3f}", ratio])
    print(
        f"\npopulation {args.population}, {args.elites} elites, {args.iterations} iterations, horizon {args.horizon}, "
        f"{args.particles} particles, 5 x 4x200 PE, TS-inf + aleatoric; {args.device}, {args.threads} threads both sides "
        f"(worker: {info['threads']}); torch {torch.__version__} (worker {info['torch']}), mbrl {info['mbrl']}; "
        f"median of {args.repeats} x {args.calls} calls each\n"
    )
    print(markdown_table(["planner", "s per call (median)", "min-max", "mbrl-lib / ours"], rows))
    if why_not:
        print(f"\n({why_not})")


if __name__ == "__main__":
    main()
