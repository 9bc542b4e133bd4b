"""Run bookkeeping: episode accounting, results file, checkpoints, log truncation, bad settings."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_mbrl.record import Run, RunResults
from torchrl_mbrl.record.files import save_checkpoint


def _batch(rewards, dones):
    r = torch.tensor(rewards, dtype=torch.float32)
    td = TensorDict(batch_size=r.shape)
    td["next", "reward"] = r.unsqueeze(-1)
    td["next", "done"] = torch.tensor(dones).unsqueeze(-1)
    return td


def _run(tmp_path, **kw):
    kw.setdefault("logger", "csv")
    return Run(tmp_path / "run", algorithm="x", env="Pendulum", seed=0, total_steps=100, progress=False, **kw)


def test_episodes_are_closed_across_batches_and_envs(tmp_path):
    run = _run(tmp_path)
    run.record(_batch([1, 2, 3], [False, False, True]))
    run.record(_batch([4, 5], [False, True]))
    assert run.results.episode_returns == [6.0, 9.0] and run.results.episode_steps == [3, 5]
    assert run.results.episode_lengths == [3, 2]
    # two envs side by side: (envs, time)
    run.record(_batch([[1, 1], [2, 2]], [[False, True], [True, False]]))
    assert run.results.episode_returns[-2:] == [2.0, 2.0]  # env 1 ends at t=0 (step 5 + 2), env 0 at t=1
    assert run.results.episode_steps[-2:] == [7, 9]
    assert RunResults.load(tmp_path / "run" / "results.json").episode_returns == run.results.episode_returns


def test_restore_truncates_the_logs_and_the_episodes(tmp_path):
    run = _run(tmp_path)
    weights = torch.nn.Linear(2, 2)
    run.record(_batch([1, 1], [False, True]))
    run.checkpoint({"net": weights})
    run.record(_batch([5, 5], [False, True]))  # lost: written after the checkpoint
    with torch.no_grad():
        weights.weight.add_(1.0)
    resumed = _run(tmp_path, resume=True)
    restored = torch.nn.Linear(2, 2)
    assert resumed.restore({"net": restored})
    assert resumed.env_steps == 2 and resumed.results.episode_returns == [2.0]
    torch.testing.assert_close(restored.weight, weights.weight - 1.0)
    lines = (tmp_path / "run" / "logs" / "scalars" / "train" / "episode_return.csv").read_text().splitlines()
    assert lines == ["step,value", "2,2.0"]


def test_action_timing_is_reported_and_survives_a_resume(tmp_path):
    from tensordict.nn import TensorDictModule

    def policy():
        return TensorDictModule(torch.nn.Linear(3, 1), in_keys=["observation"], out_keys=["action"])

    run = _run(tmp_path)
    timed = run.time_actions(policy())
    assert timed.in_keys == ["observation"] and timed.out_keys == ["action"]
    for _ in range(4):
        assert timed(TensorDict(observation=torch.ones(3)))["action"].shape == (1,)
    run.record(_batch([1, 1], [False, True]))
    run.checkpoint({})
    saved = RunResults.load(tmp_path / "run" / "results.json").metrics
    assert saved["action_selections"] == 4 and saved["action_selection_s"] == pytest.approx(
        saved["action_selection_total_s"] / 4)
    timed(TensorDict(observation=torch.ones(3)))  # after the checkpoint: lost with the resume
    resumed = _run(tmp_path, resume=True)
    resumed.restore({})
    again = resumed.time_actions(policy())
    for _ in range(2):
        again(TensorDict(observation=torch.ones(3)))
    resumed.save_results()
    assert resumed.results.metrics["action_selections"] == 6


def test_failures_are_recorded(tmp_path):
    run = _run(tmp_path)
    with pytest.raises(RuntimeError), run:
        raise RuntimeError("diverged")
    saved = RunResults.load(tmp_path / "run" / "results.json")
    assert saved.status == "failed" and "diverged" in saved.error


def test_bad_settings(tmp_path):
    with pytest.raises(ValueError, match="unknown logger 'tensorboard9'"):
        _run(tmp_path, logger="tensorboard9")
    with pytest.raises(KeyError, match="total_steps"):
        Run.from_config({"env": "Pendulum", "seed": 0, "run_dir": str(tmp_path)}, algorithm="x")
    with pytest.raises(ValueError, match="not a torchrl_mbrl.results"):
        (tmp_path / "bad.json").write_text('{"format": "other"}')
        RunResults.load(tmp_path / "bad.json")


def test_a_checkpoint_of_another_state_layout_is_named(tmp_path):
    """A recipe whose state is laid out otherwise than the checkpoint's (an earlier version) gets a clear error."""
    run = _run(tmp_path)
    run.record(_batch([1, 1], [False, True]))
    run.checkpoint({"optim_actor": torch.nn.Linear(1, 1)})
    with pytest.raises(ValueError, match="holds no ppo \\(it holds optim_actor\\): it was written by another version"):
        _run(tmp_path, resume=True).restore({"ppo": torch.nn.Linear(1, 1)})


def test_checkpoints_hold_only_the_filled_rows_of_a_replay_buffer(tmp_path):
    from torchrl.data import LazyTensorStorage, TensorDictReplayBuffer

    def buffer():
        return TensorDictReplayBuffer(storage=LazyTensorStorage(100_000), batch_size=4)

    def rows(start, n):
        td = TensorDict(observation=torch.arange(start, start + n).float()[:, None].expand(n, 50).clone(), batch_size=[n])
        td["next", "observation"] = td["observation"] + 1
        return td

    full = buffer()
    full.extend(rows(0, 200))
    run = _run(tmp_path)
    run.record(_batch([1, 1], [False, True]))
    run.checkpoint({"buffer": full})
    # 200 rows x 101 floats, not 100k rows: well under the 40 MB of the preallocated storage
    assert (tmp_path / "run" / "checkpoint.pt").stat().st_size < 1_000_000
    restored = buffer()
    _run(tmp_path, resume=True).restore({"buffer": restored})
    assert len(restored) == 200 and torch.equal(restored[:]["observation"], full[:]["observation"])
    restored.extend(rows(200, 10))  # writing goes on after the restored rows, as in the original
    full.extend(rows(200, 10))
    assert len(restored) == 210 and torch.equal(restored[:]["next", "observation"], full[:]["next", "observation"])


def test_the_random_phase_and_the_budget_are_exact_whatever_the_batch(tmp_path):
    """A collector decides random-or-policy per batch and runs whole batches: the run joins smaller collector
    batches so that 300 random steps, batches of 200 and a 700-step budget are all exact."""
    from tensordict.nn import TensorDictModule
    from torchrl.collectors import Collector

    from torchrl_mbrl.suite import make_env

    config = {"env": "Pendulum", "seed": 0, "total_steps": 700, "frames_per_batch": 200, "init_random_steps": 300,
              "run_dir": str(tmp_path / "r"), "logger": "none", "progress": False}
    run = Run.from_config(config, algorithm="test")
    assert run.collector_frames == 100
    policy = run.time_actions(TensorDictModule(torch.nn.Linear(3, 1), in_keys=["observation"], out_keys=["action"]))
    collector = Collector(make_env("Pendulum", seed=0), policy, frames_per_batch=run.collector_frames, total_frames=-1,
                          init_random_frames=300)
    run.restore({}, collector)
    sizes, random_actions = [], []
    for batch in run.collect(collector):
        sizes.append(batch.numel())
        run.record(batch)
        random_actions.append(policy.calls)
    assert sizes == [300, 200, 200] and run.env_steps == 700
    assert random_actions == [0, 200, 400], "the policy acts from step 300 on, exactly"
    assert not torch.equal(batch["observation"][:100], batch["observation"][100:]), "joined batches are copies"
    # a collector with larger batches than the run's would overshoot: named, not silently run
    run = Run.from_config({**config, "run_dir": str(tmp_path / "s")}, algorithm="test")
    with pytest.raises(ValueError, match="overshoot.*frames_per_batch=run.collector_frames \\(100\\)"):
        next(iter(run.collect(Collector(make_env("Pendulum", seed=0), policy, frames_per_batch=400, total_frames=-1))))


def test_a_recipe_schedule_of_its_own_cuts_the_batches(tmp_path):
    """``collect(batch_end=)``: phases of different batch sizes (MB-MF), and a schedule that goes nowhere is named."""
    from tensordict.nn import TensorDictModule
    from torchrl.collectors import Collector

    from torchrl_mbrl.suite import make_env

    config = {"env": "Pendulum", "seed": 0, "total_steps": 900, "run_dir": str(tmp_path / "r"), "logger": "none",
              "progress": False}
    policy = TensorDictModule(torch.nn.Linear(3, 1), in_keys=["observation"], out_keys=["action"])
    run = Run.from_config(config, algorithm="test")
    collector = Collector(make_env("Pendulum", seed=0), policy, frames_per_batch=100, total_frames=-1)
    ends = lambda start: 300 if start < 300 else min(start + 200, 900)  # noqa: E731  (one batch of 300, then 200s)
    sizes = []
    for batch in run.collect(collector, batch_end=ends):
        sizes.append(batch.numel())
        run.record(batch)
    assert sizes == [300, 200, 200, 200] and run.env_steps == 900
    run = Run.from_config({**config, "run_dir": str(tmp_path / "s")}, algorithm="test")
    with pytest.raises(ValueError, match="batch starting at env step 0 must end after it and by total_steps=900; "
                                         "the schedule says 1000"):
        next(iter(run.collect(collector, batch_end=lambda start: 1000)))


def test_wandb_ids_are_unique_per_run_folder_and_stable_across_resumes(tmp_path, monkeypatch):
    import torchrl_mbrl.record.run as run_module

    made = []

    class FakeWandb:  # records what the run asks wandb for
        def __init__(self, **kwargs):
            made.append(kwargs)

    monkeypatch.setattr(run_module, "WandbLogger", FakeWandb)
    for folder, resume in (("sweep_a/noise", False), ("sweep_a/noise", True), ("sweep_b/noise", False)):
        Run(tmp_path / folder, algorithm="sac", env="Pendulum", seed=0, total_steps=10, logger="wandb", resume=resume)
    ids = [m["id"] for m in made]
    assert ids[0] == ids[1] != ids[2] and all(m["resume"] == "allow" for m in made)


class FakeClock:
    """``time.perf_counter`` under the test's control: the phases' seconds become exact."""

    def __init__(self):
        self.now = 1000.0

    def __call__(self) -> float:
        return self.now

    def advance(self, seconds: float) -> None:
        self.now += seconds


def _slow_collector(clock, seconds_per_batch: float, steps: int = 10):
    while True:  # what a collector does on next(): step the env (here, only time passes)
        clock.advance(seconds_per_batch)
        yield _batch([1.0] * steps, [False] * (steps - 1) + [True])


def _timed_loop(run, clock, batches: int) -> None:
    collect = iter(run.collect(_slow_collector(clock, 0.25)))
    for _ in range(batches):
        run.record(next(collect))
        with run.timed("policy_update"):
            clock.advance(2.0)
            with run.timed("evaluation"):  # nested: counted once, as evaluation
                clock.advance(1.0)
            clock.advance(0.5)
        clock.advance(0.125)  # bookkeeping no phase claims


def test_phase_seconds_count_each_second_once_and_stay_within_the_wall_clock(tmp_path, monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr("time.perf_counter", clock)
    run = _run(tmp_path, logger="none", frames_per_batch=10)
    _timed_loop(run, clock, batches=4)
    run.save_results()
    saved = RunResults.load(tmp_path / "run" / "results.json")
    assert saved.phase_seconds == {"acting": 1.0, "policy_update": 10.0, "evaluation": 4.0}
    assert saved.wall_clock_s == pytest.approx(4 * (0.25 + 3.5 + 0.125))
    assert sum(saved.phase_seconds.values()) <= saved.wall_clock_s
    with pytest.raises(ValueError, match="phase names are lowercase words joined by '_'.*got 'Policy update'"):
        with run.timed("Policy update"):
            pass


def test_phase_seconds_survive_a_resume_as_the_wall_clock_does(tmp_path, monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr("time.perf_counter", clock)
    run = _run(tmp_path, logger="none", frames_per_batch=10)
    _timed_loop(run, clock, batches=2)
    run.checkpoint({})
    at_checkpoint = run.phase_seconds
    _timed_loop(run, clock, batches=1)  # lost with the resume, as its env steps are
    resumed = _run(tmp_path, logger="none", frames_per_batch=10, resume=True)
    assert resumed.restore({})
    assert resumed.phase_seconds == at_checkpoint == {"acting": 0.5, "policy_update": 5.0, "evaluation": 2.0}
    _timed_loop(resumed, clock, batches=2)
    resumed.save_results()
    saved = RunResults.load(tmp_path / "run" / "results.json")
    assert saved.phase_seconds == {"acting": 1.0, "policy_update": 10.0, "evaluation": 4.0}
    assert sum(saved.phase_seconds.values()) <= saved.wall_clock_s == pytest.approx(4 * 3.875)


def test_results_and_checkpoints_from_before_the_phases_still_load(tmp_path):
    import json

    run = _run(tmp_path, logger="none")
    run.record(_batch([1, 1], [False, True]))
    run.checkpoint({})
    path = tmp_path / "run" / "results.json"
    data = json.loads(path.read_text())
    del data["phase_seconds"]
    path.write_text(json.dumps(data))
    assert RunResults.load(path).phase_seconds == {}
    # a checkpoint of that time: no phase totals, a pickled results object without the field
    payload = torch.load(tmp_path / "run" / "checkpoint.pt", weights_only=False)
    del payload["phase_seconds"]
    del payload["results"].__dict__["phase_seconds"]
    save_checkpoint(payload, tmp_path / "run", env_steps=2)  # rewritten with its checksum
    resumed = _run(tmp_path, logger="none", resume=True)
    assert resumed.restore({}) and resumed.phase_seconds == {} and resumed.results.phase_seconds == {}
    with resumed.timed("model_fit"):
        pass
    resumed.save_results()
    assert list(RunResults.load(path).phase_seconds) == ["model_fit"]


def test_a_nested_block_of_another_name_is_a_sub_phase_counted_once(tmp_path, monkeypatch):
    clock = FakeClock()
    monkeypatch.setattr("time.perf_counter", clock)
    run = _run(tmp_path, logger="none")
    with run.timed("policy_update") as update:
        clock.advance(1.0)
        with run.timed("imagination") as imagination:  # a finer split of the update: its seconds stay in it
            clock.advance(2.0)
            with run.timed("evaluation"):  # one of the run's phases: out of the update and the sub-phase
                clock.advance(4.0)
            with run.timed("rollout") as rollout:
                clock.advance(0.5)
    assert (imagination.name, rollout.name) == ("policy_update/imagination", "policy_update/imagination/rollout")
    assert update.seconds == 7.5 and imagination.seconds == 6.5
    assert run.phase_seconds == {"policy_update": 3.5, "evaluation": 4.0}
    # a sub-phase holds its own sub-phases, as a phase holds its sub-phases
    assert run.subphase_seconds == {"policy_update/imagination": 2.5, "policy_update/imagination/rollout": 0.5}
    run.add_seconds("relabelling", 1.25)  # measured elsewhere
    run.add_seconds("policy_update/imagination", 0.5)
    run.checkpoint({})
    saved = RunResults.load(tmp_path / "run" / "results.json")
    assert saved.phase_seconds == {"policy_update": 3.5, "evaluation": 4.0, "relabelling": 1.25}
    assert saved.subphase_seconds["policy_update/imagination"] == 3.0
    resumed = _run(tmp_path, logger="none", resume=True)
    assert resumed.restore({}) and resumed.subphase_seconds == saved.subphase_seconds
    for phase, seconds in (("Model fit", 1.0), ("model_fit/", 1.0), ("model_fit", -1.0), ("model_fit", float("nan"))):
        with pytest.raises(ValueError, match="phase names are lowercase|seconds must be a finite number >= 0"):
            resumed.add_seconds(phase, seconds)


def test_a_summary_total_grows_with_each_addition_and_refuses_nan(tmp_path):
    run = Run(tmp_path / "run", algorithm="x", env="Pendulum", seed=0, total_steps=10, logger="none", progress=False)
    run.add_to_summary("ppo_s", 1.5)
    run.add_to_summary("ppo_s", 0.25)
    assert run.results.metrics["ppo_s"] == 1.75
    with pytest.raises(ValueError, match="ppo_s: amount must be finite, got nan"):
        run.add_to_summary("ppo_s", float("nan"))
    assert run.results.metrics["ppo_s"] == 1.75
