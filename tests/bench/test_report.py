"""``bench report`` on synthetic results: every table's numbers, the paper's beside them, curves and failures."""
from __future__ import annotations

import csv
import json
import re

import numpy as np
import pytest

from torchrl_mbrl.bench import expand_grid, load_sweep_config, paper_results, write_report
from torchrl_mbrl.bench.__main__ import main
from torchrl_mbrl.bench.config import RECIPES_DIR_VARIABLE, parse_overrides
from torchrl_mbrl.bench.report import collect_runs, write_curves
from torchrl_mbrl.record import RunResults


def fake_run(job, final_return: float, *, episode_len: int = 200, seconds_per_action: float = 0.01,
             phase_seconds: dict[str, float] | None = None, config: dict | None = None, run_dir=None) -> None:
    """A finished run of ``job`` (in ``run_dir``, default the job's): 20 episodes climbing linearly to
    ``final_return``; without ``phase_seconds``, as results files were written before the phases were timed."""
    run_dir = run_dir or job.run_dir
    n = job.total_steps // episode_len
    returns = np.linspace(final_return - 100, final_return, n).tolist()
    result = RunResults(job.algo, job.env, job.seed, config=config or {"frames_per_batch": 1000}, total_steps=job.total_steps,
                        env_steps=job.total_steps, episode_steps=[episode_len * (i + 1) for i in range(n)],
                        episode_returns=returns, episode_lengths=[episode_len] * n, wall_clock_s=360.0 * (job.seed + 1),
                        status="finished", metrics={"action_selection_s": seconds_per_action})
    result.save(f"{run_dir}/results.json")
    if phase_seconds is None:  # an older results file: no field at all
        data = json.loads(open(f"{run_dir}/results.json").read())
        del data["phase_seconds"]
        with open(f"{run_dir}/results.json", "w") as f:
            json.dump(data, f)
    else:
        result.phase_seconds = phase_seconds
        result.save(f"{run_dir}/results.json")
    with open(f"{run_dir}/job.json", "w") as f:
        json.dump({"job": job.to_dict(), "status": "finished", "attempts": 1}, f)


def last_window_mean(final_return: float, total_steps: int = 4000, episode_len: int = 200) -> float:
    returns = np.linspace(final_return - 100, final_return, total_steps // episode_len)
    return float(returns[-(min(5000, total_steps // 2) // episode_len):].mean())


@pytest.fixture
def sweep_dir(tmp_path):
    out = f"out={tmp_path}"
    base = load_sweep_config([out, "name=s", "algos=[pets_cem,sac]", "envs=[Pendulum,CartPole]", "seeds=2",
                              "total_steps=4000"])
    for job in expand_grid(base):
        final = {"pets_cem": 150.0, "sac": 100.0}[job.algo] + 10 * job.seed
        fake_run(job, final, seconds_per_action=0.5 if job.algo == "pets_cem" else 0.001)
    noisy = load_sweep_config([out, "name=s", "algos=[sac]", "envs=[Pendulum]", "seeds=2", "total_steps=4000",
                               "obs_noise=[0.1]"])
    for job in expand_grid(noisy)[2:]:
        fake_run(job, 50.0)
    grid = load_sweep_config([out, "name=s", "algos=[pets_cem]", "envs=[CartPole]", "seeds=1", "total_steps=4000",
                              "grid.horizon=[10,20]", "grid.population=[100,500]"])
    for job in expand_grid(grid):
        fake_run(job, job.settings["horizon"] + job.settings["population"])
    schemes = load_sweep_config([out, "name=s", "algos=[pets_cem]", "envs=[Hopper]", "seeds=1", "total_steps=4000",
                                 "schemes=[A,B]"])
    jobs = expand_grid(schemes)
    fake_run(jobs[0], 300.0, episode_len=1000)
    (tmp_path / "s" / jobs[1].key).mkdir(parents=True)
    with open(f"{jobs[1].run_dir}/job.json", "w") as f:  # a failed run
        json.dump({"job": jobs[1].to_dict(), "status": "failed", "error": "Traceback...\nValueError: boom",
                   "returncode": 1}, f)
    return tmp_path / "s"


def read_csv(path):
    with open(path) as f:
        return list(csv.DictReader(f))


def test_table1_has_ours_and_the_papers(sweep_dir):
    out = write_report(sweep_dir)
    rows = {(r["algorithm"], r["env"]): r for r in read_csv(out / "table1.csv")}
    assert set(rows) == {("pets_cem", "Pendulum"), ("pets_cem", "CartPole"), ("sac", "Pendulum"), ("sac", "CartPole")}
    ours = [last_window_mean(150.0), last_window_mean(160.0)]
    row = rows[("pets_cem", "Pendulum")]
    assert float(row["mean"]) == pytest.approx(np.mean(ours)) and float(row["std"]) == pytest.approx(np.std(ours))
    assert (row["seeds"], row["total_steps"], row["paper_mean"], row["paper_std"]) == ("2", "4000", "167.4", "53.0")
    text = (out / "table1.md").read_text()
    assert "| PETS-CEM (4,000 steps) |" in text and f"{np.mean(ours):.1f} ± {np.std(ours):.1f} (167.4 ± 53.0)" in text
    # the paper's layout: the block of the six small envs, the paper's value alone where we have no run
    assert "| algorithm | Pendulum | InvertedPendulum | Acrobot | CartPole | MountainCar | Reacher |" in text
    assert "|  (12.5 ± 29.0) |" in text and "HalfCheetah" not in text


def test_noise_hyperparameter_termination_and_wall_clock_tables(sweep_dir):
    out = write_report(sweep_dir)
    noise = (out / "noise.md").read_text()
    assert "### Pendulum" in noise and "| algorithm | clean | obs_noise=0.1 |" in noise
    assert f"{last_window_mean(50.0):.1f} ± 0.0 (169.3 ± 5.6)" in noise  # the paper's noisy-Pendulum SAC
    grid = (out / "hyperparameters.md").read_text()
    assert "| horizon \\ population | 100 | 500 |" in grid
    assert f"| horizon=20 | {last_window_mean(120.0):.1f} ± 0.0 | {last_window_mean(520.0):.1f} ± 0.0 |" in grid
    assert len(read_csv(out / "hyperparameters.csv")) == 4
    term = read_csv(out / "termination.csv")
    assert [(r["env"], r["scheme"], r["paper_mean"]) for r in term] == [("Hopper", "A", "1125.0")]
    wall = (out / "wall_clock.md").read_text()
    # pets_cem: 0.5 s per action vs Pendulum/CartPole dt of 0.05/0.02 s: not real-time; sac is
    assert "| PETS-CEM | 0.15 h, 500.00 ms/act ✗ | 0.15 h, 500.00 ms/act ✗ | no (no) |" in wall
    assert "| SAC | 0.15 h, 1.00 ms/act ✓ | 0.15 h, 1.00 ms/act ✓ | yes (yes) |" in wall
    # results without phase_seconds (written before they existed): the section as it was
    assert "by phase" not in wall and not (out / "wall_clock_phases.csv").exists()


def test_the_wall_clock_section_splits_the_time_by_phase(tmp_path):
    config = load_sweep_config([f"out={tmp_path}", "name=p", "algos=[pets_cem,sac]", "envs=[Pendulum]", "seeds=2",
                                "total_steps=4000"])
    for job in expand_grid(config):  # wall-clock 360 s (seed 0) and 720 s (seed 1) for 4000 steps
        if job.algo == "pets_cem":
            phases = {"acting": 100.0, "model_fit": 40.0}
        else:  # seed 1 of SAC has an older results file: left out of the split
            phases = {"acting": 8.0, "policy_update": 20.0, "evaluation": 4.0, "relabelling": 2.0} if job.seed == 0 else None
        fake_run(job, 100.0, phase_seconds=phases)
    out = write_report(tmp_path / "p")
    wall = (out / "wall_clock.md").read_text()
    assert "### Seconds per 1,000 env steps, by phase" in wall and wall.strip() in (out / "report.md").read_text()
    assert "| algorithm | env | steps | total | acting | model_fit | policy_update | evaluation | relabelling | rest |" in wall
    # per 1,000 steps: PETS-CEM the mean of seeds 90 and 180 s in all, of which 25 acting, 10 fitting; the rest 55 and 145
    assert "| PETS-CEM | Pendulum | 4,000 | 135 | 25 | 10 | - | - | - | 100 |" in wall
    assert "| SAC | Pendulum | 4,000 | 90 | 2 | - | 5 | 1 | 0.5 | 81.5 |" in wall
    rows = {r["algorithm"]: r for r in read_csv(out / "wall_clock_phases.csv")}
    assert rows["sac"]["seeds"] == "1" and float(rows["pets_cem"]["model_fit_s_per_1000"]) == 10.0


def test_curves_per_seed_csv_and_png(sweep_dir):
    out = write_report(sweep_dir)
    rows = read_csv(out / "curves" / "sac" / "Pendulum" / "base.csv")
    assert list(rows[0]) == ["step", "return", "seed"]
    assert {r["seed"] for r in rows} == {"0", "1"} and [r["step"] for r in rows[:4]] == ["1000", "2000", "3000", "4000"]
    assert (out / "curves" / "Pendulum.png").stat().st_size > 10_000
    assert (out / "curves" / "CartPole.png").exists()
    assert (out / "curves" / "sac_Pendulum_variants.png").exists()  # clean vs obs_noise=0.1
    assert (out / "curves" / "pets_cem" / "Hopper" / "scheme=A.csv").exists()


def test_report_lists_failed_runs_and_the_cli_writes_it(sweep_dir, tmp_path, capsys):
    assert main(["report", f"dir={sweep_dir}", f"to={tmp_path / 'r'}"]) == 0
    report = (tmp_path / "r" / "report.md").read_text()
    assert "1 failed" in report and "ValueError: boom" in report
    assert "![Pendulum](curves/Pendulum.png)" in report
    capsys.readouterr()
    assert main(["report", f"folder={sweep_dir}"]) == 2  # a user error: one line, no traceback
    assert "error: unknown report setting(s) folder" in capsys.readouterr().err
    with pytest.raises(FileNotFoundError, match="no sweep folder"):
        write_report(tmp_path / "missing")


def test_paper_data_is_the_papers_table():
    paper = paper_results()
    assert len(paper["table1"]) == 18 and all(len(envs) == 18 for envs in paper["table1"].values())
    assert paper["table1"]["gt_cem"]["HalfCheetah"] == [14777.2, 13964.2]
    assert paper["table1"]["sac"]["Humanoid-ET"] == [1794.4, 458.3]
    assert paper["table1"]["pilco"]["Ant-ET"] is None  # N. A. in the paper
    assert paper["wall_clock_hours"]["pets_cem"]["HalfCheetah"] == 15.3 and paper["real_time"]["rs"] is False
    assert paper["noise"]["td3"]["HalfCheetah"]["action_noise=0.03"] == [3941.8, 61.3]
    assert paper["termination"]["pets_cem"]["Walker2D"]["C"] == [290.6, 113.4]


def test_seeds_with_non_finite_episodes_are_counted_and_named(tmp_path):
    config = load_sweep_config([f"out={tmp_path}", "name=n", "algos=[me_trpo]", "envs=[Pendulum]", "seeds=3",
                                "total_steps=4000"])
    jobs = expand_grid(config)
    for job in jobs:
        fake_run(job, 100.0 + 10 * job.seed)
    # seed 1: one NaN reward made episodes 17 and 18 NaN (as Run.record's carry did); seed 2: no finite episode
    # at all, in the strict-JSON form (null), the way a results file holds them
    faulty = RunResults.load(f"{jobs[1].run_dir}/results.json")
    faulty.episode_returns[17:19] = [float("nan"), float("nan")]
    faulty.save(f"{jobs[1].run_dir}/results.json")
    data = json.loads(open(f"{jobs[2].run_dir}/results.json").read())
    data["episode_returns"] = [None] * len(data["episode_returns"])
    with open(f"{jobs[2].run_dir}/results.json", "w") as f:
        json.dump(data, f)

    out = write_report(tmp_path / "n")
    row = read_csv(out / "table1.csv")[0]
    assert (row["seeds"], row["seeds_nonfinite"], row["seeds_without_metric"]) == ("3", "2", "1")
    # seed 1's metric: its finite episodes of the last 2000 steps (10 of them, 2 NaN)
    seed1 = np.linspace(10.0, 110.0, 20)[10:]
    ours = [last_window_mean(100.0), float(np.delete(seed1, [7, 8]).mean())]
    assert float(row["mean"]) == pytest.approx(np.mean(ours)) and float(row["std"]) == pytest.approx(np.std(ours))
    cell = f"{np.mean(ours):.1f} ± {np.std(ours):.1f} [2 of 3 seeds with non-finite episodes; 1 of 3 seeds without a metric]"
    assert cell in (out / "table1.md").read_text()
    report = (out / "report.md").read_text()
    assert "Runs with non-finite episodes (2;" in report
    assert ("- `me_trpo/Pendulum/base/seed1` (ME-TRPO Pendulum base, seed 1, finished): episode_returns[17..18] "
            f"(ending at env steps 3,600..3,800); metric {ours[1]:.1f}, over its finite episodes (18 of its 20 training "
            "episodes)") in report
    assert ("- `me_trpo/Pendulum/base/seed2` (ME-TRPO Pendulum base, seed 2, finished): episode_returns[0..19] (ending "
            "at env steps 200..4,000); none of its 20 training episodes is finite: no metric") in report
    assert "seed0`" not in report.split("Runs with non-finite episodes")[1], "a clean run named"
    curve = read_csv(out / "curves" / "me_trpo" / "Pendulum" / "base.csv")
    assert {r["seed"] for r in curve} == {"0", "1"} and all(np.isfinite(float(r["return"])) for r in curve)


def test_stale_runs_are_left_out_and_named_and_mixed_rows_flagged(tmp_path):
    config = load_sweep_config([f"out={tmp_path}", "name=st", "algos=[svg]", "envs=[Pendulum,CartPole]", "seeds=2",
                                "total_steps=4000", "overrides.svg.batch_size=64"])
    jobs = expand_grid(config)
    for job in jobs:
        job.config = {"env": job.env, "seed": job.seed, "batch_size": 64, "run_dir": job.run_dir}
    (tmp_path / "st").mkdir()
    (tmp_path / "st" / "grid.json").write_text(json.dumps([job.to_dict() for job in jobs]))  # the sweep's last run
    recorded = {"Pendulum": [32, 64], "CartPole": [64, 64]}  # Pendulum seed 0 ran before the edit
    for job in jobs:
        fake_run(job, 100.0 + 100 * job.seed, config={"batch_size": recorded[job.env][job.seed], "frames_per_batch": 1000})
    # one bench run moved aside earlier, with its stale.json
    aside = tmp_path / "st" / "svg" / "CartPole" / "base" / "seed1.stale-1"
    fake_run(jobs[3], 999.0, config={"batch_size": 16}, run_dir=aside)
    (aside / "stale.json").write_text(json.dumps({"differs": {"batch_size": {"recorded": 16, "asked": 64}}}))
    # loose runs of another folder, whose settings differ within one row: averaged, but said so
    for seed, horizon in ((0, 10), (1, 20)):
        result = RunResults("pets_cem", "CartPole", seed, config={"horizon": horizon, "seed": seed, "run_dir": "x"},
                            total_steps=1000, env_steps=1000, episode_steps=[1000], episode_returns=[50.0],
                            episode_lengths=[1000], status="finished")
        result.save(tmp_path / "st" / "loose" / f"seed{seed}" / "results.json")

    out = write_report(tmp_path / "st", curves=False)
    rows = {(r["algorithm"], r["env"]): r for r in read_csv(out / "table1.csv")}
    pendulum, cartpole = rows[("svg", "Pendulum")], rows[("svg", "CartPole")]
    assert pendulum["seeds"] == "1" and float(pendulum["mean"]) == pytest.approx(last_window_mean(200.0))
    assert cartpole["seeds"] == "2" and float(cartpole["mean"]) < 999, "the moved-aside run was averaged in"
    assert rows[("pets_cem", "CartPole")]["mixed_settings"] == "horizon"
    report = (out / "report.md").read_text()
    assert "Runs: 7 (5 finished, 2 stale)." in report
    assert ("- `svg/Pendulum/base/seed0` (`bench run` moves it aside and runs it again): batch_size (32 recorded, 64 in "
            "the sweep)") in report
    assert ("- `svg/CartPole/base/seed1.stale-1` (moved aside by `bench run`; `svg/CartPole/base/seed1` holds the run "
            "at the sweep's settings): batch_size (16 recorded, 64 in the sweep)") in report
    assert "- PETS-CEM CartPole base: horizon 10 (`loose/seed0`), 20 (`loose/seed1`)" in report
    assert "differing between the runs of one row (see below): horizon" in report
    assert "[mixed settings: horizon]" in (out / "table1.md").read_text()


def test_what_the_results_file_flagged_non_finite_is_named_too(tmp_path, monkeypatch):
    config = load_sweep_config([f"out={tmp_path}", "name=f", "algos=[sac]", "envs=[Pendulum]", "total_steps=4000"])
    fake_run(expand_grid(config)[0], 100.0)
    load = RunResults.load

    def flagged(path):  # as a results file that wrote a non-finite value as null lists it
        result = load(path)
        result.nonfinite = ["metrics.action_selection_s"]
        return result

    monkeypatch.setattr(RunResults, "load", staticmethod(flagged))
    report = (write_report(tmp_path / "f", curves=False) / "report.md").read_text()
    assert ("- `sac/Pendulum/base/seed0` (SAC Pendulum base, seed 0, finished): non-finite when saved: "
            f"metrics.action_selection_s; metric {last_window_mean(100.0):.1f}") in report


def test_csv_numbers_are_plain_numbers(sweep_dir):
    out = write_report(sweep_dir)
    tables = sorted(out.glob("*.csv"))
    assert {p.stem for p in tables} >= {"overview", "table1", "noise", "hyperparameters", "termination", "wall_clock"}
    for path in tables:
        with open(path) as f:
            for row in csv.reader(f):
                formatted = [cell for cell in row if re.fullmatch(r"-?\d{1,3}(,\d{3})+(\.\d+)?", cell)]
                assert not formatted, f"{path.name}: {formatted} formatted as text"
    assert {r["total_steps"] for r in read_csv(out / "table1.csv")} == {"4000"}
    assert {r["total_steps"] for r in read_csv(out / "wall_clock.csv")} == {"4000"}
    assert "| PETS-CEM (4,000 steps) |" in (out / "table1.md").read_text()  # formatted in Markdown only


def figures_of(records, out):
    """write_curves's figures, by file name: what each axes draws (read before the figure is closed)."""
    seen = {}

    def keep(path, fig):
        ax = fig.axes[0]
        seen[path.name] = {
            "lines": {line.get_label(): line for line in ax.get_lines()},
            "paper": {line.get_gid(): line for line in ax.get_lines() if line.get_gid()},
            "legend": [t.get_text() for t in ax.get_legend().get_texts()],
            "xscale": ax.get_xscale(),
            "bands": [c for c in ax.collections],
        }

    written = write_curves(records, out, on_figure=keep)
    return seen, written


def test_curves_mark_single_points_label_the_band_draw_the_paper_and_go_log_for_far_budgets(tmp_path):
    short = load_sweep_config([f"out={tmp_path}", "name=c", "algos=[gt_rs]", "envs=[Pendulum]", "seeds=2",
                               "total_steps=400"])
    for job in expand_grid(short):  # 400 steps in iterations of 1000: a curve of one point
        fake_run(job, 150.0 + 20 * job.seed)
    long = load_sweep_config([f"out={tmp_path}", "name=c", "algos=[sac]", "envs=[Pendulum]", "seeds=2",
                              "total_steps=10000"])
    for job in expand_grid(long):
        fake_run(job, 100.0 + 10 * job.seed)
    seen, written = figures_of(collect_runs(tmp_path / "c"), tmp_path / "report")
    figure = seen["Pendulum.png"]
    gt_rs, sac = figure["lines"]["GT-RS (2 seeds)"], figure["lines"]["SAC (2 seeds)"]
    assert len(gt_rs.get_xdata()) == 1 and gt_rs.get_marker() == "o", "a one-point curve draws nothing"
    assert len(sac.get_xdata()) == 10 and sac.get_marker() in (None, "None", "")
    # the seeds' range: a band for SAC, a vertical bar at GT-RS's one point, from the per-seed curve CSV
    rows = read_csv(tmp_path / "report" / "curves" / "gt_rs" / "Pendulum" / "base.csv")
    finals = sorted(float(r["return"]) for r in rows)
    bar = next(c for c in figure["bands"] if len(c.get_segments()) == 1 and len(c.get_segments()[0]) == 2)
    assert sorted(bar.get_segments()[0][:, 1].tolist()) == pytest.approx(finals)
    assert "shaded: min–max over the seeds" in figure["legend"]
    # the paper's Table 1 value, dashed, in the curve's colour; the legend says what the dashed lines are
    paper = paper_results()["table1"]
    for name, algo, line in (("GT-RS", "gt_rs", gt_rs), ("SAC", "sac", sac)):
        reference = figure["paper"][f"paper: {name}"]
        assert reference.get_linestyle() == "--" and reference.get_color() == line.get_color()
        assert set(reference.get_ydata()) == {paper[algo]["Pendulum"][0]}
    assert "dashed: the paper, 200k steps (the curve's colour)" in figure["legend"]
    assert figure["xscale"] == "log", "400 and 10,000 steps on one linear axis"
    png = plt_imread(tmp_path / "report" / "curves" / "Pendulum.png")
    assert png.shape[0] > 100 and png.shape[1] > 100 and png[..., :3].std() > 0  # a drawn image, not a blank one


def plt_imread(path):
    import matplotlib.pyplot as plt

    return plt.imread(path)


def test_curves_of_close_budgets_keep_a_linear_axis(sweep_dir, tmp_path):
    seen, _ = figures_of(collect_runs(sweep_dir), tmp_path / "report")
    assert seen["Pendulum.png"]["xscale"] == "linear"
    noisy = seen["sac_Pendulum_variants.png"]
    # a variant's paper value comes from its own table (the noise table for obs_noise=0.1)
    reference = noisy["paper"]["paper: obs_noise=0.1"]
    assert set(reference.get_ydata()) == {paper_results()["noise"]["sac"]["Pendulum"]["obs_noise=0.1"][0]}


def test_overview_merges_sweeps_ours_beside_the_paper(tmp_path):
    small = load_sweep_config([f"out={tmp_path}", "name=small", "algos=[sac,pets_cem]", "envs=[Pendulum,HalfCheetah]",
                               "seeds=2", "total_steps=4000"])
    for job in expand_grid(small):
        fake_run(job, 100.0 + 10 * job.seed)
    full = load_sweep_config([f"out={tmp_path}", "name=full", "algos=[sac]", "envs=[Pendulum]", "seeds=1",
                              "total_steps=10000"])
    for job in expand_grid(full):
        fake_run(job, 300.0)
    dirs = [tmp_path / "small", tmp_path / "full"]
    out = write_report(dirs, tmp_path / "merged", tables=["overview"])
    assert sorted(p.name for p in out.iterdir()) == ["overview.csv", "overview.md"]  # only the table asked for
    rows = read_csv(out / "overview.csv")
    assert len(rows) == 5  # sac Pendulum twice (two sweeps, two budgets)
    sac = {(r["sweep"], r["total_steps"]): r for r in rows if (r["algorithm"], r["env"]) == ("sac", "Pendulum")}
    assert set(sac) == {(str(dirs[0]), "4000"), (str(dirs[1]), "10000")}
    assert sac[(str(dirs[1]), "10000")]["shown"] == "True" and sac[(str(dirs[0]), "4000")]["shown"] == "False"
    paper = paper_results()["table1"]
    assert sac[(str(dirs[1]), "10000")]["paper_mean"] == str(paper["sac"]["Pendulum"][0])
    text = (out / "overview.md").read_text()
    ours = last_window_mean(300.0, 10000)
    sac_pendulum = (f"{ours:.1f} ± 0.0 (1 seed, 10k) vs paper {paper['sac']['Pendulum'][0]:.1f} ± "
                    f"{paper['sac']['Pendulum'][1]:.1f}")
    cheetah = [last_window_mean(100.0), last_window_mean(110.0)]
    pets_cheetah = (f"{np.mean(cheetah):.1f} ± {np.std(cheetah):.1f} (2 seeds, 4k) vs paper "
                    f"{paper['pets_cem']['HalfCheetah'][0]:.1f} ± {paper['pets_cem']['HalfCheetah'][1]:.1f}")
    assert "| algorithm | Pendulum |" in text and "| algorithm | HalfCheetah |" in text  # the paper's env blocks
    assert f"| SAC | {sac_pendulum} |" in text and f"| PETS-CEM | {pets_cheetah} |" in text
    # the first lines say how to make it again: that command writes the same file
    command = next(line.strip() for line in text.splitlines()[:6] if line.strip().startswith("python -m"))
    assert command.startswith("python -m torchrl_mbrl.bench report dir=[")
    values = parse_overrides(command.split()[4:])
    again = write_report(values["dir"], tmp_path / "again", tables=values["tables"])
    assert (again / "overview.md").read_text().replace("again", "merged") == text
    # the full report has it too, beside report.md
    full_out = write_report(tmp_path / "small", curves=False)
    assert "## Overview: ours beside the paper" in (full_out / "report.md").read_text()
    assert (full_out / "overview.md").exists()


def test_report_refuses_unknown_tables_and_several_folders_without_a_destination(tmp_path, sweep_dir):
    with pytest.raises(ValueError, match="unknown table.s. tabel1; valid: overview, table1"):
        write_report(sweep_dir, tables=["tabel1"])
    with pytest.raises(ValueError, match="2 sweep folders: name the report folder"):
        write_report([sweep_dir, sweep_dir])


@pytest.fixture
def own_recipes(tmp_path, monkeypatch):
    """A recipes folder of one recipe, ``myalgo``, declaring its display name and its row in the paper (SAC's)."""
    folder = tmp_path / "recipes" / "myalgo"
    folder.mkdir(parents=True)
    (folder / "myalgo.py").write_text('DISPLAY_NAME = "My Algo"\nPAPER_KEY = "sac"\n\n\ndef train(cfg):\n    pass\n')
    (folder / "config.yaml").write_text("seed: 0\n")
    monkeypatch.setenv(RECIPES_DIR_VARIABLE, str(tmp_path / "recipes"))


def test_names_and_paper_rows_come_from_the_recipes(tmp_path, own_recipes):
    for algo in ("myalgo", "pets_cem"):  # pets_cem: no recipe in that folder, its names fall back
        result = RunResults(algo, "Pendulum", 0, config={"frames_per_batch": 1000}, total_steps=1000, env_steps=1000,
                            episode_steps=[1000], episode_returns=[100.0], episode_lengths=[1000], status="finished")
        result.save(tmp_path / "o" / algo / "results.json")
    text = (write_report(tmp_path / "o", curves=False) / "table1.md").read_text()
    rows = [line for line in text.splitlines() if line.startswith(("| PETS-CEM", "| My Algo"))]
    assert [row.split(" (")[0] for row in rows] == ["| PETS-CEM", "| My Algo"]  # the paper's row order: SAC's last
    sac = paper_results()["table1"]["sac"]["Pendulum"]
    assert f"100.0 ± 0.0 ({sac[0]:.1f} ± {sac[1]:.1f})" in rows[1]
