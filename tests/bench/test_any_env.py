"""The harness on any env string: suite names, ``gym:<id>``, ``dmc:<domain>-<task>`` and registered names are
validated, get safe run folders, reach the recipe's process with the user's registrations, and are reported with
ours alone where the paper has no value; the random-policy baseline beside them."""
from __future__ import annotations

import csv
import importlib.util
import json
import os
import sys
from pathlib import Path

import pytest

from torchrl_mbrl.bench import expand_grid, load_sweep_config, run_sweep, write_report
from torchrl_mbrl.bench.config import env_folder, parse_overrides
from torchrl_mbrl.bench.grid import job_environment
from torchrl_mbrl.bench.report import collect_runs
from torchrl_mbrl.envs.tasks import ENV_MODULES_VARIABLE, get_task, register_env, unregister_env
from torchrl_mbrl.record import RunResults
from torchrl_mbrl.seeding import spawn_seeds

ROOT = Path(__file__).resolve().parents[2]
ENVS = "envs=[Pendulum,gym:Pendulum-v1,dmc/cartpole-swingup]"


def test_every_env_form_gets_a_safe_run_folder_and_reaches_the_recipe_as_written(tmp_path):
    config = load_sweep_config([f"out={tmp_path}", "algos=[sac]", ENVS, "total_steps=1000"])
    assert config.envs == ["Pendulum", "gym:Pendulum-v1", "dmc:cartpole-swingup"], "dmc/ is recorded as dmc:"
    jobs = expand_grid(config)
    assert [job.key for job in jobs] == ["sac/Pendulum/base/seed0", "sac/gym-Pendulum-v1/base/seed0",
                                         "sac/dmc-cartpole-swingup/base/seed0"]
    assert all(Path(job.run_dir).parent.parent.parent == (tmp_path / "sweep" / "sac").resolve() for job in jobs)
    assert "env=gym:Pendulum-v1" in jobs[1].command() and "env=dmc:cartpole-swingup" in jobs[2].command()
    # the suite's folders are those of the committed results
    assert [env_folder(e) for e in ("Hopper-ET", "Swimmer-v0", "SlimHumanoid")] == ["Hopper-ET", "Swimmer-v0", "SlimHumanoid"]
    assert env_folder("gym:ALE/Pong-v5") == "gym-ALE-Pong-v5" and env_folder(".hidden env") == "_hidden-env"


def test_a_budget_per_recipe_and_env(tmp_path):
    config = load_sweep_config([f"out={tmp_path}", "algos=[pets_cem,sac]", "envs=[gym:Pendulum-v1,dmc/cartpole-swingup]",
                                "total_steps={pets_cem: {gym:Pendulum-v1: 2000, dmc/cartpole-swingup: 3000}, sac: 500}"])
    assert {(j.algo, j.env, j.total_steps) for j in expand_grid(config)} == {
        ("pets_cem", "gym:Pendulum-v1", 2000), ("pets_cem", "dmc:cartpole-swingup", 3000),
        ("sac", "gym:Pendulum-v1", 500), ("sac", "dmc:cartpole-swingup", 500)}
    assert parse_overrides(["total_steps={pets_cem:{gym:Pendulum-v1:2000,dmc:cartpole-swingup:3000},sac:500}"]) == {
        "total_steps": {"pets_cem": {"gym:Pendulum-v1": 2000, "dmc:cartpole-swingup": 3000}, "sac": 500}}
    with pytest.raises(ValueError, match=r"^total_steps.pets_cem has no budget for dmc:cartpole-swingup$"):
        load_sweep_config(["algos=[pets_cem]", "envs=[gym:Pendulum-v1,dmc:cartpole-swingup]",
                           "total_steps={pets_cem: {gym:Pendulum-v1: 2000}}"])
    with pytest.raises(ValueError, match=r"total_steps must be integers >= 1 \(per recipe, or per recipe and env\)"):
        load_sweep_config(["algos=[pets_cem]", "envs=[gym:Pendulum-v1]", "total_steps={pets_cem: {gym:Pendulum-v1: 0}}"])


def test_two_envs_of_one_folder_and_schemes_beyond_the_suite_are_refused_in_one_line():
    register_env("gym-Pendulum-v1", lambda: get_task("gym:Pendulum-v1").make())
    try:
        with pytest.raises(ValueError, match=r"^envs 'gym:Pendulum-v1' and 'gym-Pendulum-v1' would share the run "
                                             r"folder 'gym-Pendulum-v1'; keep one of them"):
            load_sweep_config(["algos=[sac]", "envs=[gym:Pendulum-v1,gym-Pendulum-v1]"])
    finally:
        unregister_env("gym-Pendulum-v1")
    with pytest.raises(ValueError, match=r"^env 'dmc:cartpole-swingup' with schemes \['C'\]: early-termination "
                                         r"schemes exist only for the suite's envs"):
        load_sweep_config(["algos=[pets_cem]", "envs=[dmc:cartpole-swingup]", "schemes=[C]"])


def test_the_jobs_carry_the_users_env_modules_and_where_to_import_them_from(tmp_path, monkeypatch):
    (tmp_path / "my_envs.py").write_text("")
    monkeypatch.syspath_prepend(str(tmp_path))
    assert job_environment({ENV_MODULES_VARIABLE: " my_envs , json"}) == {
        ENV_MODULES_VARIABLE: "my_envs,json", "PYTHONPATH": os.pathsep.join([str(tmp_path.resolve()),
                                                                             str(Path(json.__file__).parents[1])])}
    assert job_environment({"PYTHONPATH": "/somewhere"}) == {}, "without registrations the jobs get nothing extra"
    monkeypatch.setenv(ENV_MODULES_VARIABLE, "my_envs")
    job = expand_grid(load_sweep_config([f"out={tmp_path}", "algos=[sac]", "envs=[Pendulum]"]))[0]
    assert job.environ[ENV_MODULES_VARIABLE] == "my_envs"
    assert job.environ["PYTHONPATH"].split(os.pathsep)[0] == str(tmp_path.resolve())
    assert json.loads(json.dumps(job.to_dict()))["environ"] == job.environ, "the job record carries it to any launcher"


PROBE = '''import hydra
from dataclasses import dataclass
from torchrl_mbrl.envs import get_task
from torchrl_mbrl.recipe import RunSettings, check_config, exit_on_config_error

@dataclass
class ProbeSettings(RunSettings):
    pass

def configure(cfg, command_line=()):
    return check_config(cfg, ProbeSettings, name="probe")

@hydra.main(config_path=".", config_name="config", version_base=None)
def main(cfg):
    with exit_on_config_error():
        settings = configure(cfg)
    task = get_task(settings.env)
    raise RuntimeError(f"probe saw {task.name} ({task.kind}), observation_dim={task.observation_dim}")

if __name__ == "__main__":
    main()
'''


def test_a_users_registered_env_reaches_the_jobs_process(tmp_path, monkeypatch):
    """A module of TORCHRL_MBRL_ENVS that only the driver's path finds (as from its working directory) registers
    the env in the recipe's process too: the probe recipe builds it and says what it saw."""
    recipe = tmp_path / "recipes" / "probe"
    recipe.mkdir(parents=True)
    (recipe / "config.yaml").write_text(
        "env: Pendulum\nseed: 0\ntotal_steps: 10\nobs_noise: 0.0\naction_noise: 0.0\ndevice: cpu\nrun_dir: runs/x\n"
        "logger: none\nwandb_project: p\nwandb_group: null\nwandb_mode: offline\nresume: false\ncheckpoint_every: 0\n"
        "progress: false\nhydra: {run: {dir: '${run_dir}'}, output_subdir: null}\n")
    (recipe / "probe.py").write_text(PROBE)
    user = tmp_path / "user"
    user.mkdir()
    (user / "probe_envs.py").write_text(
        "from torchrl.envs import GymEnv\nfrom torchrl_mbrl.envs import register_env\n\n"
        "register_env('probe_pendulum', lambda: GymEnv('Pendulum-v1'), horizon=200)\n")
    monkeypatch.syspath_prepend(str(user))
    monkeypatch.setenv(ENV_MODULES_VARIABLE, "probe_envs")
    monkeypatch.delenv("PYTHONPATH", raising=False)
    try:
        summary = run_sweep(load_sweep_config([f"out={tmp_path}", "name=probe", f"recipes_dir={recipe.parent}",
                                               "algos=[probe]", "envs=[probe_pendulum]", "total_steps=10"]))
    finally:
        unregister_env("probe_pendulum")
    assert summary.failed == {"probe/probe_pendulum/base/seed0":
                              "RuntimeError: probe saw probe_pendulum (registered), observation_dim=3"}


def test_random_baseline_follows_the_recipes_env_seeds_and_writes_its_table(tmp_path, monkeypatch):
    spec = importlib.util.spec_from_file_location("random_baseline", ROOT / "benchmarks" / "random_baseline.py")
    baseline = importlib.util.module_from_spec(spec)
    monkeypatch.setitem(sys.modules, "random_baseline", baseline)  # its dataclass looks itself up there
    spec.loader.exec_module(baseline)
    sweep = tmp_path / "pets.yaml"
    sweep.write_text("name: pets\nalgos: [pets_cem]\nenvs: [Pendulum, gym:Pendulum-v1]\nseeds: 2\n")
    path = baseline.main([str(sweep), "--episodes", "2", "--out", str(tmp_path)])
    assert path == tmp_path / "pets" / "random.md"
    text = path.read_text()
    assert f"    python benchmarks/random_baseline.py {sweep} --episodes 2 --out {tmp_path}\n" in text
    assert "the `spawned` stream" in text
    rows = list(csv.DictReader(path.with_suffix(".csv").read_text().splitlines()))
    assert [(r["env"], r["seeds"], r["episodes"]) for r in rows] == [("Pendulum", "2", "4"), ("gym:Pendulum-v1", "2", "4")]
    assert all(float(r["min"]) < float(r["mean"]) < float(r["max"]) for r in rows)
    assert float(rows[1]["max"]) < -500, "Gymnasium's Pendulum under random actions scores about -1200"
    # the env seeds of a shooting recipe's run (its spawn_seeds(seed, 3)[0]) and of SAC's (the seed itself)
    assert [baseline.env_seed(s, "spawned") for s in (0, 1)] == [spawn_seeds(s, 3)[0] for s in (0, 1)]
    assert baseline.env_seed(4, "run") == 4
    assert (baseline.stream_of(["pets_cem", "gt_rs"]), baseline.stream_of(["sac", "ppo"])) == ("spawned", "run")
    one = baseline.random_returns("gym:Pendulum-v1", [0, 1], 2)
    assert one.returns == baseline.random_returns("gym:Pendulum-v1", [0, 1], 2).returns, "not reproducible"
    assert one.returns[2:] == baseline.random_returns("gym:Pendulum-v1", [1], 2).returns, "seeds are not independent"
    with pytest.raises(SystemExit):
        baseline.main(["--envs", "gym:Pendulum-v9"])
    with pytest.raises(ValueError, match="seed their envs differently: pass --seed-stream"):
        baseline.stream_of(["pets_cem", "sac"])


def fake_run(job, final_return: float) -> None:
    """A finished run of ``job``: 20 episodes of 200 steps ending at ``final_return``, as the harness records it."""
    n = job.total_steps // 200
    RunResults(job.algo, job.env, job.seed, config={"frames_per_batch": 1000}, total_steps=job.total_steps,
               env_steps=job.total_steps, episode_steps=[200 * (i + 1) for i in range(n)],
               episode_returns=[final_return - 100 + 100 * i / (n - 1) for i in range(n)], episode_lengths=[200] * n,
               wall_clock_s=360.0, status="finished", metrics={"action_selection_s": 0.01}).save(f"{job.run_dir}/results.json")
    Path(job.run_dir, "job.json").write_text(json.dumps({"job": job.to_dict(), "status": "finished", "attempts": 1}))


def test_a_report_of_envs_beyond_the_suite_shows_ours_alone_in_sweep_order(tmp_path):
    config = load_sweep_config([f"out={tmp_path}", "name=any", "algos=[sac]", "seeds=2", "total_steps=4000",
                                "envs=[gym:Pendulum-v1,Pendulum,dmc:cartpole-swingup]", "obs_noise=[0.1]"])
    jobs = expand_grid(config)
    (tmp_path / "any").mkdir()
    (tmp_path / "any" / "grid.json").write_text(json.dumps([job.to_dict() for job in jobs]))
    for job in jobs:
        Path(job.run_dir).mkdir(parents=True)
        fake_run(job, -100.0 + 10 * job.seed)
    baselines = tmp_path / "random.csv"
    baselines.write_text("env,seeds,episodes,mean,std,min,max\ngym:Pendulum-v1,2,20,-1200.5,250.0,-1700,-800\n"
                         "Pendulum,2,20,-300.0,20.0,-350,-250\n")
    out = write_report(tmp_path / "any", baselines=baselines)
    overview = (out / "overview.md").read_text()
    assert f"baselines={baselines.as_posix()}" in overview
    # the suite's block first (with the paper), then the others in the sweep's order (gym: before dmc:)
    assert "| algorithm | Pendulum |" in overview and "| algorithm | gym:Pendulum-v1 | dmc:cartpole-swingup |" in overview
    assert "| SAC | -118.7 ± 5.0 (2 seeds, 4k) vs paper" in overview
    other = overview.split("| algorithm | gym:Pendulum-v1")[1]
    assert "paper" not in other.split("| Random policy")[0], "a cell without a paper value shows ours alone"
    assert "| Random policy | -1200.5 ± 250.0 (20 episodes) |  |" in other
    assert "| Random policy | -300.0 ± 20.0 (20 episodes) vs paper" in overview
    table1 = (out / "table1.md").read_text()
    assert "| SAC (4,000 steps) | -118.7 ± 5.0 | -118.7 ± 5.0 |" in table1
    wall = list(csv.DictReader((out / "wall_clock.csv").read_text().splitlines()))
    assert [(r["env"], r["env_dt"] != "") for r in wall] == [
        ("Pendulum", True), ("gym:Pendulum-v1", False), ("dmc:cartpole-swingup", False)]
    assert "### gym:Pendulum-v1" in (out / "noise.md").read_text()
    curves = sorted(p.relative_to(out / "curves").as_posix() for p in (out / "curves").rglob("*") if p.is_file())
    assert curves == sorted(["Pendulum.png", "gym-Pendulum-v1.png", "dmc-cartpole-swingup.png",
                             "sac_Pendulum_variants.png", "sac_gym-Pendulum-v1_variants.png",
                             "sac_dmc-cartpole-swingup_variants.png",
                             *(f"sac/{e}/{v}.csv" for e in ("Pendulum", "gym-Pendulum-v1", "dmc-cartpole-swingup")
                               for v in ("base", "obs_noise=0.1"))])
    assert {r.env for r in collect_runs(tmp_path / "any")} == {"Pendulum", "gym:Pendulum-v1", "dmc:cartpole-swingup"}


def test_a_sweep_over_a_suite_a_gym_and_a_dmc_env_runs_and_reports(tmp_path):
    """PPO at a tiny budget on Pendulum, gym:Pendulum-v1 and dmc:cartpole-swingup, end to end: every run finishes,
    and the report has ours alone where the paper has no value."""
    args = [f"out={tmp_path}", "name=any", "algos=[ppo]", ENVS, "total_steps=1000", "jobs=1",
            "overrides.ppo={frames_per_batch: 500, epochs: 1, value_epochs: 1, num_minibatches: 2, checkpoint_every: 0}"]
    summary = run_sweep(load_sweep_config(args))
    assert sorted(summary.finished) == ["ppo/Pendulum/base/seed0", "ppo/dmc-cartpole-swingup/base/seed0",
                                        "ppo/gym-Pendulum-v1/base/seed0"], str(summary)
    out = write_report(tmp_path / "any")
    overview = (out / "overview.md").read_text()
    block = overview.split("| algorithm | gym:Pendulum-v1 | dmc:cartpole-swingup |")[1]
    cells = block.split("\n")[2].split(" | ")
    assert cells[0] == "| PPO" and all("(1 seed, 1k)" in c and "paper" not in c and "n/a" not in c for c in cells[1:])
    assert "| PPO | " in overview.split("| algorithm | Pendulum |")[1] and "vs paper" in overview
    assert (out / "curves" / "gym-Pendulum-v1.png").exists() and (out / "curves" / "dmc-cartpole-swingup.png").exists()
    assert "3 finished" in (out / "report.md").read_text()
