"""Keys in one place: a key rename made on the world model flows to its trainer, its default loss, the model env
and the imagined collector; fit, imagine and plan end to end on an env whose entries are not the defaults."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict
from torchrl.data import LazyTensorStorage, ReplayBuffer
from torchrl.envs import GymEnv, RenameTransform, TransformedEnv
from torchrl.envs.utils import check_env_specs

from torchrl_mbrl.envs.imagined import ModelEnv
from torchrl_mbrl.modules import EnsembleWorldModel
from torchrl_mbrl.objectives import DynamicsLoss, MultiStepDynamicsLoss
from torchrl_mbrl.planners import CEMOptimizer, MPCPlanner
from torchrl_mbrl.trainers import DynamicsTrainer

OBS, NEXT_OBS, REWARD = "obs", ("next", "obs"), ("next", "rew")


def _renamed_pendulum() -> TransformedEnv:
    """Gymnasium's Pendulum with its observation written at "obs" and its reward at "rew"."""
    env = TransformedEnv(GymEnv("Pendulum-v1"), RenameTransform(["observation", "reward"], ["obs", "rew"]))
    env.set_seed(0)
    return env


def _model(**kwargs) -> EnsembleWorldModel:
    return EnsembleWorldModel(3, 1, num_members=2, hidden_sizes=(64, 64), observation_key=OBS,
                              next_observation_key=NEXT_OBS, reward_key=REWARD, **kwargs)


def test_the_default_loss_and_the_trainer_read_the_models_keys():
    model = _model(learn_reward=True)
    loss = DynamicsLoss(model)
    assert (loss.tensor_keys.observation, loss.tensor_keys.next_observation, loss.tensor_keys.reward) == (OBS, NEXT_OBS, REWARD)
    assert loss.tensor_keys.action == "action"
    assert MultiStepDynamicsLoss(_model()).tensor_keys.observation == OBS
    trainer = DynamicsTrainer(model)
    assert trainer.keys == (OBS, "action", NEXT_OBS) and trainer.reward_key == REWARD
    # keys given to the trainer, or set on the loss afterwards, still win
    assert DynamicsTrainer(model, observation_key="o").keys[0] == "o"
    loss.set_keys(observation="o")
    assert loss.tensor_keys.observation == "o"


def test_fit_imagine_and_plan_with_renamed_keys():
    torch.manual_seed(0)
    env = _renamed_pendulum()
    buffer = ReplayBuffer(storage=LazyTensorStorage(2000))
    for _ in range(5):
        buffer.extend(env.rollout(200).reshape(-1))
    assert OBS in buffer[:] and "observation" not in buffer[:]

    model = _model(learn_reward=True, propagation="fixed_model")
    fit = DynamicsTrainer(model, epochs=40, batch_size=64, seed=0).fit(buffer)  # no key arguments
    assert fit.best_val_mse is not None and max(fit.best_val_mse) < 0.2, fit.best_val_mse

    imagined = ModelEnv(model, env=env, start_observations=buffer[:][OBS])  # the keys come from the model
    assert imagined.observation_key == OBS and list(imagined.observation_spec.keys()) == [OBS]
    check_env_specs(imagined)
    start = buffer[:16]
    td = imagined.rollout(5, auto_reset=False, tensordict=imagined.reset(start.select(OBS)))
    assert td[NEXT_OBS].shape == (16, 5, 3) and td["next", "reward"].shape == (16, 5, 1)
    # the first imagined step is close to the real one (the model was fitted on these keys, not on zeros)
    one = imagined.step(imagined.reset(start.select(OBS, "action")))
    assert (one[NEXT_OBS] - start[NEXT_OBS]).abs().mean() < 0.2

    planner = MPCPlanner(imagined, CEMOptimizer(population=64, num_elites=8, iterations=2), horizon=5, seed=0)
    assert planner.in_keys == [OBS]  # the planner reads the model env's key: no argument names it
    action = planner(TensorDict({OBS: start[OBS][:2]}, batch_size=[2]))["action"]
    assert action.shape == (2, 1) and bool((action.abs() <= 2.0).all())  # Pendulum-v1's torque bound


def test_a_model_env_over_the_default_keys_names_the_missing_key():
    model = _model(learn_reward=True)
    imagined = ModelEnv(model, env=_renamed_pendulum())
    with pytest.raises(KeyError, match=r"reads 'obs'.*keys: \['observation', 'action'\].*observation_key="):
        imagined.step(TensorDict(observation=torch.zeros(2, 3), action=torch.zeros(2, 1), batch_size=[2]))
    with pytest.raises(ValueError, match=r"holds \['observation'\] and no 'obs' \(observation_key= sets the name\)"):
        ModelEnv(model, observation_spec=imagined.observation_spec[OBS], action_spec=imagined.action_spec).reset(
            TensorDict(observation=torch.zeros(2, 3), batch_size=[2]))
    with pytest.raises(KeyError, match=r"no observation 'observation' \(its observations: \['obs'\]\).*flat_float_env"):
        ModelEnv(EnsembleWorldModel(3, 1, learn_reward=True, hidden_sizes=(8,)), env=_renamed_pendulum())
