"""The exact-resume check the eq-tdmpc tests share: a loaded agent continues as the saved one."""

from __future__ import annotations

import numpy as np
import torch

LOSS_KEYS = ("total_loss", "consistency_loss", "reward_loss", "value_loss", "pi_loss")


def assert_resumed_exactly(agent, loaded, logs_a: list[dict], logs_b: list[dict], act_a, act_b) -> None:
    """The same losses logged after the save, the same action, and the same weights, bit for bit."""
    assert len(logs_a) == len(logs_b) > 0
    for ra, rb in zip(logs_a, logs_b):
        assert {k: ra.get(k) for k in LOSS_KEYS} == {k: rb.get(k) for k in LOSS_KEYS}
    np.testing.assert_array_equal(act_a, act_b)
    for (ka, va), (kb, vb) in zip(agent.model.state_dict().items(), loaded.model.state_dict().items()):
        assert ka == kb and torch.equal(va, vb)
