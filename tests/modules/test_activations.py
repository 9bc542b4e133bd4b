"""The one activation table: every name works in the ensembles and the actors, bad names are named."""
from __future__ import annotations

import pytest
import torch
from tensordict import TensorDict

from torchrl_mbrl.modules import ACTIVATIONS, EnsembleMLP, gaussian_actor, q_network
from torchrl_mbrl.modules.activations import activation


@pytest.mark.parametrize("name", list(ACTIVATIONS))
def test_every_name_builds_an_ensemble_and_an_actor(name):
    x = torch.randn(10, 4)
    torch.testing.assert_close(activation(name, inplace=True)(x.clone()), activation(name)(x))
    net = EnsembleMLP(2, 4, 3, hidden_sizes=(8,), activation=name)
    with torch.no_grad():  # the in-place path
        fast, _ = net(x.expand(2, 10, 4))
    torch.testing.assert_close(fast, net(x.expand(2, 10, 4))[0])
    q = q_network(4, 1, hidden_sizes=(8,), activation=name)
    td = TensorDict(observation=x, action=torch.zeros(10, 1), batch_size=[10])
    assert q(td)["state_action_value"].shape == (10, 1)


def test_swish_is_silu():
    x = torch.randn(10)
    torch.testing.assert_close(activation("swish")(x), x * torch.sigmoid(x))


def test_an_unknown_name_is_named_with_the_valid_ones():
    error = "unknown activation 'gelu9'; valid: relu, swish, silu, tanh, elu, identity"
    with pytest.raises(ValueError, match=error):
        EnsembleMLP(2, 4, 3, activation="gelu9")
    with pytest.raises(ValueError, match=error):
        gaussian_actor(4, 1, activation="gelu9")
