"""BatchSchedule: the run's batches (the random phase first), the collector's frames, resume offsets, the join."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_mbrl.record import Run
from torchrl_mbrl.record.batches import BatchSchedule


def _parts(frames: int, count: int = 1000, envs: int = 0):
    """A collector's batches of ``frames`` steps (``envs`` > 0: that many envs side by side, time last); the reward
    is the step's index, so a joined batch shows which steps it holds."""
    step = 0
    for _ in range(count):
        if envs:
            reward = torch.arange(step, step + frames, dtype=torch.float32).reshape(frames // envs, envs).T
        else:
            reward = torch.arange(step, step + frames, dtype=torch.float32)
        yield TensorDict({("next", "reward"): reward.unsqueeze(-1)}, batch_size=reward.shape)
        step += frames


def test_the_random_phase_is_a_batch_of_its_own_and_the_last_batch_is_cut_to_the_budget():
    schedule = BatchSchedule(1000, random_steps=300, frames_per_batch=200)
    assert schedule.batches() == [(0, 300), (300, 500), (500, 700), (700, 900), (900, 1000)]
    assert schedule.collector_frames == 100
    assert [schedule.batch_end(s) for s in (0, 299, 300, 499, 900)] == [300, 300, 500, 500, 1000]


@pytest.mark.parametrize("total, random_steps, frames, expected", [
    (1000, 0, None, [(0, 1000)]),                       # one batch
    (1000, 250, None, [(0, 250), (250, 1000)]),         # the random phase, then the rest
    (100, 300, 50, [(0, 100)]),                         # a budget inside the random phase
    (700, 0, 300, [(0, 300), (300, 600), (600, 700)]),  # no random phase
])
def test_batches_of_other_schedules(total, random_steps, frames, expected):
    schedule = BatchSchedule(total, random_steps, frames)
    assert schedule.batches() == expected
    assert all((end - start) % schedule.collector_frames == 0 for start, end in expected)


def test_a_resumed_run_goes_on_with_the_batches_it_had_left():
    schedule = BatchSchedule(1000, random_steps=300, frames_per_batch=200)
    assert schedule.batches(start=500) == schedule.batches()[2:]
    assert schedule.batches(start=1000) == []
    # an extended budget (a resume with a larger total_steps) grows the last batch back to a full one
    assert BatchSchedule(1300, 300, 200).batches(start=900) == [(900, 1100), (1100, 1300)]


def test_join_makes_the_schedules_batches_from_the_collectors():
    schedule = BatchSchedule(1000, random_steps=300, frames_per_batch=200)
    joined = list(schedule.join(_parts(schedule.collector_frames), 0))
    assert [b.numel() for b in joined] == [300, 200, 200, 200, 100]
    assert torch.equal(joined[1].get(("next", "reward")).flatten(), torch.arange(300, 500, dtype=torch.float32))
    resumed = list(schedule.join(_parts(100), 500))  # the collector of a run resumed at env step 500
    assert [b.numel() for b in resumed] == [200, 200, 100]


def test_join_concatenates_along_time_with_several_envs():
    schedule = BatchSchedule(40, frames_per_batch=20)
    joined = list(schedule.join(_parts(10, envs=2), 0))
    assert [tuple(b.batch_size) for b in joined] == [(2, 10), (2, 10)]
    assert joined[0].get(("next", "reward"))[0, :, 0].tolist() == [0, 2, 4, 6, 8, 10, 12, 14, 16, 18]


def test_join_times_each_collector_batch_and_refuses_a_collector_that_overshoots():
    schedule = BatchSchedule(100, frames_per_batch=30)
    opened = []

    class Timed:
        def __enter__(self):
            opened.append(1)

        def __exit__(self, *exc):
            return False

    assert [b.numel() for b in schedule.join(_parts(10), 0, timed=Timed)] == [30, 30, 30, 10]
    assert len(opened) == 10
    with pytest.raises(ValueError, match=r"overshoot the run's batch ending at env step 30.*collector_frames \(10\)"):
        list(schedule.join(_parts(20), 0))


def test_join_with_a_schedule_of_the_recipes_own():
    schedule = BatchSchedule(100)
    ends = list(schedule.join(_parts(10), 0, batch_end=lambda step: step + (20 if step < 40 else 60)))
    assert [b.numel() for b in ends] == [20, 20, 60]
    with pytest.raises(ValueError, match="the batch starting at env step 0 must end after it and by total_steps=100"):
        list(schedule.join(_parts(10), 0, batch_end=lambda step: 200))


def test_bad_schedules_are_refused():
    with pytest.raises(ValueError, match="need total_steps >= 1, got 0"):
        BatchSchedule(0)
    with pytest.raises(ValueError, match="need frames_per_batch >= 1 and random_steps >= 0, got 0, 0"):
        BatchSchedule(10, 0, 0)
    with pytest.raises(ValueError, match="need frames_per_batch >= 1 and random_steps >= 0, got None, -1"):
        BatchSchedule(10, -1)


def test_run_collect_follows_its_schedule(tmp_path):
    run = Run(tmp_path / "run", algorithm="x", env="Pendulum", seed=0, total_steps=1000, progress=False, logger="none",
              random_steps=300, frames_per_batch=200)
    assert run.collector_frames == run.schedule.collector_frames == 100
    spans = []
    for batch in run.collect(_parts(run.collector_frames)):
        start = run.env_steps
        run.results.env_steps += batch.numel()  # what record() advances
        spans.append((start, run.env_steps))
    assert spans == run.schedule.batches()
    run.finish()
