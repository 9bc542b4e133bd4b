"""The LQR blocks and the iLQG planner: closed-form optimum, damping, line search, warm start, learning."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import Bounded

from torchrl_mbrl.envs import RewardFunction
from torchrl_mbrl.planners import DampingSchedule, ILQRPlanner, closed_loop_rollout, line_search, lqr_backward
from torchrl_mbrl.suite import env_spec, ground_truth_dynamics, make_env

F64 = torch.float64


class LinearModel:
    """x' = A x + B u, with the ``predict`` contract."""

    differentiable = True

    def __init__(self, A, B):
        self.A, self.B = A, B

    def predict(self, obs, act):
        return obs @ self.A.T + act @ self.B.T


def _lq_problem(seed=0, n=4, d=3, a=2, horizon=6):
    gen = torch.Generator().manual_seed(seed)
    A = torch.eye(d, dtype=F64) + 0.1 * torch.randn(d, d, generator=gen, dtype=F64)
    B = torch.randn(d, a, generator=gen, dtype=F64)
    Q, R = torch.diag(torch.tensor([1.0, 2.0, 0.5], dtype=F64)), 0.3 * torch.eye(a, dtype=F64)
    Qf = 3 * Q
    x0 = torch.randn(n, d, generator=gen, dtype=F64)
    u = torch.randn(n, horizon, a, generator=gen, dtype=F64)
    return A, B, Q, R, Qf, x0, u


def _lq_optimum(A, B, Q, R, Qf, x0, horizon):
    """argmin_U of the stacked quadratic program X = Phi x0 + Gamma U."""
    d, a = B.shape
    Phi = torch.cat([torch.linalg.matrix_power(A, t) for t in range(horizon + 1)], 0)
    Gamma = torch.zeros((horizon + 1) * d, horizon * a, dtype=F64)
    for t in range(1, horizon + 1):
        for s in range(t):
            Gamma[t * d : (t + 1) * d, s * a : (s + 1) * a] = torch.linalg.matrix_power(A, t - 1 - s) @ B
    Qbar, Rbar = torch.block_diag(*([Q] * horizon + [Qf])), torch.block_diag(*([R] * horizon))
    return -torch.linalg.solve(Gamma.T @ Qbar @ Gamma + Rbar, Gamma.T @ Qbar @ Phi @ x0.T).T.reshape(len(x0), horizon, a)


def _expansion(A, B, Q, R, Qf, x, u):
    n, horizon, a = u.shape
    d = A.shape[0]
    lx = torch.cat([x[:, :horizon] @ Q, (x[:, horizon] @ Qf)[:, None]], 1)
    lxx = torch.cat([Q.expand(n, horizon, d, d), Qf.expand(n, 1, d, d)], 1)
    return (A.expand(n, horizon, d, d), B.expand(n, horizon, d, a), lx, u @ R, lxx, R.expand(n, horizon, a, a),
            torch.zeros(n, horizon, a, d, dtype=F64))


def _quadratic_cost(Q, R, Qf, model):
    def transition(x, u):
        return model.predict(x, u), 0.5 * ((x @ Q) * x).sum(-1) + 0.5 * ((u @ R) * u).sum(-1)

    return transition, lambda x: 0.5 * ((x @ Qf) * x).sum(-1)


def _nominal(transition, terminal, x0, u):
    n, horizon, a = u.shape
    d = x0.shape[-1]
    zeros = torch.zeros(n, horizon, a, d, dtype=F64)
    return closed_loop_rollout(transition, terminal, x0[:, None].expand(n, horizon + 1, d), u, zeros, zeros[..., 0],
                               torch.zeros(n, dtype=F64))


def test_one_undamped_full_step_is_the_closed_form_lq_optimum():
    A, B, Q, R, Qf, x0, u = _lq_problem()
    transition, terminal = _quadratic_cost(Q, R, Qf, LinearModel(A, B))
    x, u, cost = _nominal(transition, terminal, x0, u)
    solution = lqr_backward(*_expansion(A, B, Q, R, Qf, x, u), damping=0.0)
    new_x, new_u, new_cost = closed_loop_rollout(transition, terminal, x, u, solution.K, solution.k, torch.ones(len(x0), dtype=F64))
    torch.testing.assert_close(new_u, _lq_optimum(A, B, Q, R, Qf, x0, u.shape[1]), atol=1e-6, rtol=0)
    # on a quadratic problem the predicted change is the actual one
    predicted = solution.expected_linear + solution.expected_quadratic
    torch.testing.assert_close(predicted, new_cost.sum(-1) - cost.sum(-1))
    assert solution.solved.all()


def _two_candidate_expansion():
    """The LQ problem's expansion around two nominal trajectories, ``luu`` a copy the test may spoil."""
    A, B, Q, R, Qf, x0, u = _lq_problem(n=2)
    transition, terminal = _quadratic_cost(Q, R, Qf, LinearModel(A, B))
    x, u, _ = _nominal(transition, terminal, x0, u)
    fx, fu, lx, lu, lxx, luu, lux = _expansion(A, B, Q, R, Qf, x, u)
    return u, (fx, fu, lx, lu, lxx, luu.clone(), lux)


def test_an_indefinite_candidate_is_damped_alone_and_a_step_budget_stops_the_pass():
    u, (fx, fu, lx, lu, lxx, luu, lux) = _two_candidate_expansion()
    luu[0] = -50 * torch.eye(2, dtype=F64)  # candidate 0: Quu indefinite until damped
    both = lqr_backward(fx, fu, lx, lu, lxx, luu, lux, damping=0.1)
    alone = lqr_backward(fx[1:], fu[1:], lx[1:], lu[1:], lxx[1:], luu[1:], lux[1:], damping=0.1)
    assert both.damping[0] > 0.1 and both.damping[1] == 0.1 and both.solved.all()
    torch.testing.assert_close(both.K[1], alone.K[0])
    torch.testing.assert_close(both.k[1], alone.k[0])
    # after its restarts candidate 0 holds the controller of a clean pass at its final damping
    again = lqr_backward(fx[:1], fu[:1], lx[:1], lu[:1], lxx[:1], luu[:1], lux[:1], damping=both.damping[:1])
    assert again.damping[0] == both.damping[0]
    torch.testing.assert_close(both.K[0], again.K[0])
    # a budget of 3 ticks: only the last 3 steps get a controller, and the pass reports it unsolved
    short = lqr_backward(fx[1:], fu[1:], lx[1:], lu[1:], lxx[1:], luu[1:], lux[1:], damping=0.1, step_budget=3)
    assert not short.solved.any()
    assert (short.k[0, :3] == 0).all() and (short.k[0, 3:] != 0).any()
    torch.testing.assert_close(short.k[0, 3:], alone.k[0, 3:])
    # restarts count in the budget: a horizon plus one tick solves candidate 1, not the restarted candidate 0
    tight = lqr_backward(fx, fu, lx, lu, lxx, luu, lux, damping=0.1, step_budget=u.shape[1] + 1)
    assert tight.solved.tolist() == [False, True]
    with pytest.raises(ValueError, match="lux: expected shape"):
        lqr_backward(fx, fu, lx, lu, lxx, luu, lux[:, :-1])


def test_a_candidate_gives_up_past_the_maximum_damping_or_when_it_cannot_grow():
    u, (fx, fu, lx, lu, lxx, luu, lux) = _two_candidate_expansion()
    luu[0] = -1e6 * torch.eye(2, dtype=F64)
    capped = lqr_backward(fx, fu, lx, lu, lxx, luu, lux, damping=0.1,
                          schedule=DampingSchedule(initial=0.1, minimum=1e-3, maximum=10.0))
    assert capped.solved.tolist() == [False, True] and capped.damping[0] > 10
    assert (capped.K[0] == 0).all() and (capped.k[0] == 0).all() and capped.expected_linear[0] == 0
    # a zero damping with a zero floor cannot grow: the candidate gives up instead of looping
    stuck = lqr_backward(fx, fu, lx, lu, lxx, luu, lux, damping=0.0, schedule=DampingSchedule(initial=0.0, minimum=0.0))
    assert stuck.solved.tolist() == [False, True] and (stuck.k[0] == 0).all()


def test_damping_schedule_follows_the_multiplier_rule():
    schedule = DampingSchedule()  # 0.1, 1e-3, 1e10, 1.6
    mu, mult = schedule.increase(torch.tensor([0.1]), torch.tensor([1.0]))
    torch.testing.assert_close((mu, mult), (torch.tensor([0.16]), torch.tensor([1.6])))
    mu, mult = schedule.decrease(torch.tensor([0.1]), torch.tensor([0.1]))  # MBBL's episode-start multiplier
    torch.testing.assert_close((mu, mult), (torch.tensor([0.1 * 0.0625]), torch.tensor([0.0625])))
    mu, _ = schedule.decrease(torch.tensor([1e-3]), torch.tensor([1.0]))  # at the floor it stays there
    torch.testing.assert_close(mu, torch.tensor([1e-3]))
    with pytest.raises(ValueError, match="factor > 1"):
        DampingSchedule(factor=1.0)


def test_the_line_search_rejects_a_step_that_does_not_improve():
    A, B, Q, R, Qf, x0, u = _lq_problem(n=3)
    transition, terminal = _quadratic_cost(Q, R, Qf, LinearModel(A, B))
    x, u, cost = _nominal(transition, terminal, x0, u)
    solution = lqr_backward(*_expansion(A, B, Q, R, Qf, x, u), damping=0.0)
    solution.k[0] = -solution.k[0] * 100  # candidate 0 steps uphill at every alpha tried
    solution.K[0] = 0
    new_x, new_u, new_cost, accepted = line_search(transition, terminal, x, u, cost, solution, max_backtracks=3)
    assert accepted.tolist() == [False, True, True]
    torch.testing.assert_close(new_u[0], u[0])
    torch.testing.assert_close(new_cost[0], cost[0])
    assert (new_cost[1:].sum(-1) < cost[1:].sum(-1)).all()


@pytest.mark.parametrize("steps_per_pass", [1, 2, 5])
def test_the_line_search_keeps_the_first_accepted_step_size(steps_per_pass):
    """A step 30 times too long: on an LQ problem the cost falls only for alpha < 2/30, so alpha = 1 and 1/5
    are rejected and 1/25 (the third, past a chunk boundary when two are tried per pass) is kept, although
    1/125 would also be accepted."""
    A, B, Q, R, Qf, x0, u = _lq_problem(n=2)
    transition, terminal = _quadratic_cost(Q, R, Qf, LinearModel(A, B))
    x, u, cost = _nominal(transition, terminal, x0, u)
    solution = lqr_backward(*_expansion(A, B, Q, R, Qf, x, u), damping=0.0)
    optimum = _lq_optimum(A, B, Q, R, Qf, x0, u.shape[1])
    solution.k *= 30
    solution.expected_linear *= 30
    solution.expected_quadratic *= 900
    _, new_u, _, accepted = line_search(transition, terminal, x, u, cost, solution, max_backtracks=5,
                                        steps_per_pass=steps_per_pass)
    assert accepted.all()
    torch.testing.assert_close(new_u, u + 1.2 * (optimum - u))  # alpha = 1/25: 30/25 of the optimal step


def _lq_planner(A, B, Q, R, Qf, **kwargs):
    model = LinearModel(A, B)
    reward = lambda obs, act: -0.5 * (((obs @ Q) * obs).sum(-1) + ((act @ R) * act).sum(-1))  # noqa: E731
    spec = Bounded(-100.0, 100.0, shape=(B.shape[1],), dtype=F64)
    return ILQRPlanner(model, reward, spec, **kwargs)


def test_the_planner_reaches_the_lq_optimum_in_one_undamped_iteration():
    A, B, Q, R, _, x0, _ = _lq_problem(n=2)
    # the planner's terminal cost is -reward(x_H, 0) = x'Qx / 2
    planner = _lq_planner(A, B, Q, R, Q, horizon=6, iterations=1, num_trajectories=3, seed=0,
                          damping=DampingSchedule(initial=0.0, minimum=0.0))
    plan = planner.plan(x0)
    torch.testing.assert_close(plan, _lq_optimum(A, B, Q, R, Q, x0, 6), atol=1e-6, rtol=0)


def test_the_warm_start_shifts_and_episode_starts_redraw():
    A, B, Q, R, _, x0, _ = _lq_problem(n=2)
    planner = _lq_planner(A, B, Q, R, Q, horizon=5, iterations=0, num_trajectories=4, seed=0, initial_multiplier=0.1)
    planner.plan(x0)
    first = planner._actions.clone()
    planner._mu.fill_(7.0)  # as if line searches had failed: each plan starts from at most the initial damping
    planner._multiplier.fill_(2.56)
    planner.plan(x0, new_episode=torch.tensor([False, True]))
    torch.testing.assert_close(planner._actions[0], torch.roll(first[0], -1, dims=-2))  # the first action wraps
    assert not torch.allclose(planner._actions[1], torch.roll(first[1], -1, dims=-2))
    assert (planner._actions[1].abs() <= 100).all()
    assert (planner._mu == 0.1).all()
    assert planner._multiplier[0].tolist() == [2.56] * 4 and planner._multiplier[1].tolist() == [0.1] * 4
    planner.reset()
    assert planner._actions is None


def test_planner_state_round_trips_and_writes_clipped_actions():
    spec = make_env("Pendulum").action_spec
    build = lambda: ILQRPlanner(ground_truth_dynamics("Pendulum"), RewardFunction(env_spec("Pendulum")), spec,  # noqa: E731
                                horizon=5, iterations=2, num_trajectories=3, seed=3)
    planner = build()
    td = TensorDict(observation=torch.tensor([[0.0, 1.0, 0.5]]), batch_size=[1])
    planner(td.clone())
    saved = planner.state_dict()
    expected = planner(td.clone())["action"]
    twin = build()
    twin.load_state_dict(saved)
    torch.testing.assert_close(twin(td.clone())["action"], expected)
    # the candidates' generator travels too: an episode start redraws the same candidates
    fresh = td.clone().set("is_init", torch.ones(1, 1, dtype=torch.bool))
    torch.testing.assert_close(twin(fresh.clone())["action"], planner(fresh.clone())["action"])
    assert expected.dtype == torch.float32 and expected.abs().max() <= 1
    assert set(twin.reset_timings()) == {"linearize", "quadratize", "backward", "forward"}
    with pytest.raises(ValueError, match="num_trajectories must be >= 1"):
        ILQRPlanner(ground_truth_dynamics("Pendulum"), RewardFunction(env_spec("Pendulum")), spec, num_trajectories=0)
    with pytest.raises(ValueError, match="mjd"):
        ILQRPlanner(ground_truth_dynamics("Pendulum"), RewardFunction(env_spec("Pendulum")), spec, linearization="mjd")


def _episode_returns(name, seeds, steps, **kwargs) -> list[float]:
    """One episode per seed, all planned by one planner in one batch (a row per env)."""
    envs = [make_env(name, seed=seed) for seed in seeds]
    spec = envs[0].action_spec
    planner = ILQRPlanner(ground_truth_dynamics(name, num_threads=1), RewardFunction(env_spec(name)), spec, seed=0, **kwargs)
    tds = [env.reset() for env in envs]
    returns = [0.0] * len(envs)
    for _ in range(steps):
        obs = torch.stack([td["observation"] for td in tds])
        actions = planner.plan(obs)[:, 0].clamp(-1, 1).float()
        for i, env in enumerate(envs):
            td = env.step(tds[i].set("action", actions[i]))
            returns[i] += float(td["next", "reward"])
            tds[i] = td["next"]
    return returns


@pytest.mark.usefixtures("one_thread")
def test_ilqg_swings_up_pendulum_with_exact_derivatives():
    # MBBL's settings; paper 160.8 +- 29.8. Calibration, these seeds: 166.2, 199.9, 167.3 (median 167.3)
    returns = _episode_returns("Pendulum", [0, 1, 2], 200, steps_per_pass=10)
    assert sorted(returns)[1] > 140, returns


@pytest.mark.usefixtures("one_thread")
def test_ilqg_balances_inverted_pendulum_with_finite_differences():
    # a cut-down planner (depth 10, 5 iterations, 5 candidates) on MBBL's finite differences; paper -0.0.
    # Calibration, these seeds: -0.0, -0.0, -0.0 (a fallen pole scores about -80 to -180 per episode)
    returns = _episode_returns("InvertedPendulum", [0, 1, 2], 100, horizon=10, iterations=5, num_trajectories=5,
                               steps_per_pass=10, linearization="fd")
    assert min(returns) > -1.0, returns


class HoledModel:
    """Pendulum's true dynamics, NaN where ``hole(action, call)`` says (the fault of reliability probes 29-32);
    multiplying by NaN keeps the autograd graph, as a NaN from a network would."""

    differentiable = True

    def __init__(self, hole):
        self.truth, self.hole, self.calls = ground_truth_dynamics("Pendulum"), hole, 0

    def predict(self, obs, act):
        self.calls += 1
        nxt = self.truth.predict(obs, act)
        mask = self.hole(act, self.calls).expand_as(nxt)
        return torch.where(mask, nxt * float("nan"), nxt)


def _nan_planner(hole, **kwargs):
    spec = make_env("Pendulum").action_spec
    return ILQRPlanner(HoledModel(hole), RewardFunction(env_spec("Pendulum")), spec, horizon=10, iterations=3,
                       num_trajectories=5, linearization="autograd", seed=0, **kwargs)


def _start_states(n=4):
    angle = torch.linspace(-3.0, 3.0, n, dtype=F64)
    return torch.stack([angle.cos(), angle.sin(), torch.zeros(n, dtype=F64)], -1)


def test_a_model_nan_everywhere_is_refused_not_planned():
    planner = _nan_planner(lambda act, call: torch.ones_like(act[..., :1], dtype=torch.bool))
    with pytest.warns(RuntimeWarning, match="non-finite"), pytest.raises(ValueError, match=r"all 5 candidate costs are non-finite .* 4 of 4 start states: the model \(HoledModel\)"):
        planner.plan(_start_states())


def test_a_hole_in_the_model_is_avoided_and_counted():
    # NaN for actions > 0.5: most 10-step candidates cross it somewhere; none may act into it
    planner = _nan_planner(lambda act, call: act[..., :1] > 0.5)
    with pytest.warns(RuntimeWarning, match="candidate costs are non-finite"):
        plan = planner.plan(_start_states(16))
    assert torch.isfinite(plan[:, 0]).all() and (plan[:, 0] <= 0.5).all()
    assert 0 < planner.nonfinite_candidates <= planner.evaluated_candidates == 80


def test_one_transient_nan_does_not_poison_later_plans():
    # the model's first call (the nominal rollouts' first step) is NaN, every later call healthy
    planner = _nan_planner(lambda act, call: torch.full_like(act[..., :1], call == 1, dtype=torch.bool))
    obs = _start_states()
    with pytest.warns(RuntimeWarning), pytest.raises(ValueError, match="all 5 candidate costs are non-finite"):
        planner.plan(obs)
    for _ in range(3):  # the NaN warm start is redrawn, not shifted on
        plan = planner.plan(obs)
        assert torch.isfinite(plan).all()
        assert torch.isfinite(planner.get_extra_state()["actions"]).all()
    assert planner.nonfinite_candidates == 20  # the healthy plans added none


def test_candidates_broken_by_a_transient_hole_are_redrawn():
    # one call with a hole for actions > 0.5 leaves some candidates NaN; the next (healthy) plan redraws them
    planner = _nan_planner(lambda act, call: (act[..., :1] > 0.5) & (call == 1))
    obs = _start_states()
    with pytest.warns(RuntimeWarning):
        planner.plan(obs)
    assert not torch.isfinite(planner.get_extra_state()["actions"]).all()  # the fault took hold
    planner.plan(obs)
    assert torch.isfinite(planner.get_extra_state()["actions"]).all()
    # a NaN warm start restored from a checkpoint is redrawn the same way
    state = planner.get_extra_state()
    state["actions"][0, 0, 3] = float("nan")
    state["mu"][1, 2] = float("inf")
    planner.set_extra_state(state)
    planner.plan(obs)
    assert torch.isfinite(planner.get_extra_state()["actions"]).all() and torch.isfinite(planner.get_extra_state()["mu"]).all()
