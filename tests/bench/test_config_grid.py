"""Sweep settings and grid expansion: parsing, validation with clear errors, and the jobs each axis makes."""
from __future__ import annotations

import pytest

from torchrl_mbrl.bench import SweepConfig, expand_grid, load_sweep_config, parse_overrides, variant_name


def sweep(*overrides: str, tmp_path=None) -> SweepConfig:
    return load_sweep_config([*([f"out={tmp_path}"] if tmp_path else []), *overrides])


def test_overrides_parse_as_yaml_with_hydra_dicts_and_dotted_keys():
    values = parse_overrides(["algos=[pets_cem,sac]", "seeds=4", "total_steps={sac:10000,pets_cem:600}",
                              "grid.horizon=[10,20]", "grid.population=[100]", "address=ray://10.0.0.1:10001",
                              "retry_failed=false", "obs_noise=[0.1,0.01]"])
    assert values == {"algos": ["pets_cem", "sac"], "seeds": 4, "total_steps": {"sac": 10000, "pets_cem": 600},
                      "grid": {"horizon": [10, 20], "population": [100]}, "address": "ray://10.0.0.1:10001",
                      "retry_failed": False, "obs_noise": [0.1, 0.01]}
    with pytest.raises(ValueError, match="expected key=value, got 'seeds'"):
        parse_overrides(["seeds"])


def test_config_file_then_command_line(tmp_path):
    path = tmp_path / "sweep.yaml"
    path.write_text("name: study\nalgos: [gt_rs]\nenvs: [Pendulum]\nseeds: 3\ngrid: {horizon: [5, 10]}\n")
    config = load_sweep_config([f"config={path}", "seeds=[7]", "grid.population=[20]"])
    assert (config.name, config.seed_list, config.grid) == ("study", [7], {"horizon": [5, 10], "population": [20]})


@pytest.mark.parametrize(
    ("overrides", "message"),
    [
        (["algoz=[sac]"], "unknown sweep setting.*algoz.*valid: name, algos"),
        (["algos=[pets]"], "unknown algorithm 'pets'; valid .*pets_cem.*sac"),
        (["envs=[Cheetah]"], r"unknown env 'Cheetah'.*expected a suite env \(Pendulum, ...\), gym:<id>, dmc:<domain>"),
        (["envs=[gym:Pendulum-v9]"], r"unknown Gymnasium id 'Pendulum-v9' in 'gym:Pendulum-v9'.*gym:Pendulum-v1"),
        (["envs=[dmc:cartpole-flyaway]"], r"cartpole-flyaway"),
        (["envs=[gym/Pendulum-v1]"], r"unknown env 'gym/Pendulum-v1' \(did you mean 'gym:Pendulum-v1'\?\)"),
        (["envs=[3]"], r"envs holds 3, not an env string; valid: a suite env"),
        (["algos=[pets_cem]", "schemes=[A,B]", "envs=[gym:Hopper-v5]"],
         r"env 'gym:Hopper-v5' with schemes \['A', 'B'\]: early-termination schemes exist only for the suite's envs "
         r"with an -ET pair \(Ant, Walker2D, Hopper, SlimHumanoid, Humanoid\); run it in a sweep without schemes"),
        (["seeds=0"], "seeds must be a count >= 1"),
        (["seeds=[1,1]"], "distinct seeds"),
        (["seeds=true"], "seeds must be a count >= 1 or a list of distinct seeds >= 0, got True"),
        (["jobs=true"], "jobs must be an integer >= 0, got True"),
        (["retry_failed=maybe"], "retry_failed must be true or false, got 'maybe'"),
        (["obs_noise=[-0.1]"], r"obs_noise must be a list of noise levels >= 0, got \[-0.1\]"),
        (["launcher=kubernetes"], "unknown launcher 'kubernetes'; valid: local, ray, slurm"),
        (["noise_mode=both"], "unknown noise_mode 'both'; valid: one_at_a_time, product"),
        (["algos=[sac]", "grid.horizon=[10]"], "grid key 'horizon' is a setting of none of sac"),
        (["algos=[sac]", "overrides.sac.popsize=5"], "sac has no setting 'popsize'.*valid: env, seed"),
        (["algos=[sac]", "overrides.sacc.lr=1"], "overrides for unknown recipe 'sacc'; valid: all, gps, gt_cem"),
        (["algos=[sac]", "overrides.td3.learning_rate=1"], "td3 has no setting 'learning_rate'"),
        (["algos=[sac]", "schemes=[B]", "envs=[Hopper]"], "schemes need recipes with a termination option; sac"),
        (["algos=[gt_cem]", "schemes=[F]", "envs=[Hopper]"], "unknown scheme 'F'; valid: A, B, C, D, E"),
        (["algos=[gt_cem]", "schemes=[A,B]", "envs=[Humanoid]"], "no early-termination pair"),
        (["algos=[sac,td3]", "total_steps={sac:10}"], "total_steps has no budget for td3"),
        (["total_steps=sac:10"], "total_steps must be an integer or a mapping"),
    ],
)
def test_bad_settings_name_the_value_and_the_choices(overrides, message):
    with pytest.raises(ValueError, match=message):
        load_sweep_config(overrides)


def test_grid_is_the_product_of_algorithms_envs_and_seeds(tmp_path):
    config = sweep("algos=[gt_rs,sac]", "envs=[Pendulum,CartPole,Reacher]", "seeds=2",
                   "total_steps={gt_rs:400,sac:1000}", tmp_path=tmp_path)
    jobs = expand_grid(config)
    assert len(jobs) == 2 * 3 * 2
    assert len({job.run_dir for job in jobs}) == len(jobs)
    assert {(j.algo, j.total_steps) for j in jobs} == {("gt_rs", 400), ("sac", 1000)}
    first = jobs[0]
    assert first.key == "gt_rs/Pendulum/base/seed0" and first.run_dir == str((tmp_path / "sweep" / first.key).resolve())
    command = first.command()
    assert command[1].endswith("recipes/shooting/shooting.py") and command[2] == "--config-name=gt_rs"
    assert {"env=Pendulum", "seed=0", "total_steps=400", "resume=true", f"run_dir={first.run_dir}"} <= set(command)


def test_noise_axis_runs_each_level_alone_or_the_product(tmp_path):
    args = ("algos=[sac]", "envs=[HalfCheetah]", "obs_noise=[0.1,0.01]", "action_noise=[0.1,0.03]")
    jobs = expand_grid(sweep(*args, tmp_path=tmp_path))
    assert [variant_name(j.axes) for j in jobs] == [
        "base", "obs_noise=0.1", "obs_noise=0.01", "action_noise=0.1", "action_noise=0.03"]
    assert jobs[1].settings == {"obs_noise": 0.1} and "obs_noise=0.1" in jobs[1].command()
    product = expand_grid(sweep(*args, "noise_mode=product", tmp_path=tmp_path))
    assert len(product) == 4 and product[0].axes == {"obs_noise": 0.1, "action_noise": 0.1}


def test_schemes_pick_the_env_variant_and_the_planning_rule(tmp_path):
    jobs = expand_grid(sweep("algos=[pets_cem]", "envs=[Hopper,Ant-ET]", "schemes=[A,B,C,D,E]", tmp_path=tmp_path))
    table = {(j.env, j.axes["scheme"]): (j.settings["termination"], j.settings["reward_observation"],
                                         j.settings["termination_grace"]) for j in jobs}
    assert table == {
        ("Hopper", "A"): ("ignore", "current", 0), ("Hopper-ET", "B"): ("ignore", "next", 0),
        ("Hopper-ET", "C"): ("mask", "current", 0), ("Hopper-ET", "D"): ("ignore", "current", 0),
        ("Hopper-ET", "E"): ("mask", "current", 100),
        ("Ant", "A"): ("ignore", "current", 0), ("Ant-ET", "B"): ("ignore", "next", 0),
        ("Ant-ET", "C"): ("mask", "current", 0), ("Ant-ET", "D"): ("ignore", "current", 0),
        ("Ant-ET", "E"): ("mask", "current", 100),
    }


def test_hyperparameter_grid_applies_where_the_recipe_has_the_key(tmp_path):
    config = sweep("algos=[pets_cem,sac]", "envs=[CartPole]", "grid.horizon=[10,20,30]", "grid.population=[100,500]",
                   "overrides.all.device=cpu", "overrides.pets_cem.num_elites=10", tmp_path=tmp_path)
    jobs = expand_grid(config)
    planner = [j for j in jobs if j.algo == "pets_cem"]
    assert len(planner) == 6 and len([j for j in jobs if j.algo == "sac"]) == 1
    assert variant_name(planner[0].axes) == "horizon=10,population=100"
    assert planner[0].settings == {"device": "cpu", "num_elites": 10, "horizon": 10, "population": 100}
    assert "population=100" in planner[0].command() and "num_elites=10" in planner[0].command()


def test_wandb_runs_of_a_sweep_share_one_group(tmp_path):
    job = expand_grid(sweep("name=study", "algos=[sac]", "envs=[Pendulum]", "logger=wandb", tmp_path=tmp_path))[0]
    assert {"logger=wandb", "wandb_group=study", "wandb_mode=offline"} <= set(job.command())
    csv_job = expand_grid(sweep("algos=[sac]", "envs=[Pendulum]", tmp_path=tmp_path))[0]
    assert "logger=csv" in csv_job.command() and not any(a.startswith("wandb") for a in csv_job.command())
