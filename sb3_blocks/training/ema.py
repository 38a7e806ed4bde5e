"""An exponential moving average (EMA) of a policy's weights, kept while a run trains and
evaluated in place of the weights themselves (the curriculum's ``ema_horizon``).

Off-policy actors swing from one update to the next: checkpoints of one 3-block run 10k env
steps apart succeed in 0.42-0.53 of the same 100 fresh starts.  The mean of a few
consecutive checkpoints (:mod:`sb3_blocks.training.averaging`) lies between the swings: over
seven windows of four runs it scored 0.04 above its checkpoints' mean (-0.03 to +0.14), and
the mean of four P2V3GMX checkpoints got 0.56 of 300 fresh starts where the last of them
alone got 0.46 (BENCHMARKS.md, twenty-fourth and twenty-fifth sessions), as weight averaging
does in RL (Nikishin et al. 2018, "Improving stability in deep RL with weight averaging").
The EMA is that average kept online, so that a stage's evaluations, and the threshold that
ends it, judge the averaged weights, not one point of the swing.

With ``theta_t`` the policy's floating-point tensors (every tensor of its ``state_dict``:
actor, critics, target critics, input normaliser statistics) after env step ``t`` and ``H``
the horizon in env steps::

    bar_theta_0 = theta_0                        (the weights at the stage's first step)
    bar_theta_t = d * bar_theta_{t-1} + (1 - d) * theta_t,   d = exp(-1 / H)

so a step ``k`` steps back weighs ``exp(-k / H)``: the mean age of the average is ``~H``.
Training never sees the average: it is swapped in for an evaluation (or a save) and the
trained tensors are put back bit for bit (:meth:`PolicyEMA.swapped_in`).
"""

from __future__ import annotations

import math
from contextlib import contextmanager
from typing import Any, Dict, Iterator, List

import torch
from torch import nn


def check_horizon(horizon: Any, what: str = "the EMA horizon", hint: str = "") -> float:
    """``horizon`` as a float, if it is a positive number of env steps.

    :param what: how the message names it
    :param hint: said after the rule (e.g. how to switch the average off)
    :raises ValueError: otherwise, naming ``what`` and the value
    """
    if isinstance(horizon, bool) or not isinstance(horizon, (int, float)) or not horizon > 0:
        raise ValueError(f"{what} must be a positive number of env steps{hint}, got {horizon!r}")
    return float(horizon)


class PolicyEMA:
    """The EMA of ``policy``'s floating-point tensors (see the module docstring).

    :param policy: the module whose ``state_dict`` is averaged (an SB3 policy)
    :param horizon: ``H``, env steps (> 0): the average forgets a step's weights by ``1/e``
        every ``H`` steps
    :raises ValueError: when ``horizon`` is not a positive number
    """

    def __init__(self, policy: nn.Module, horizon: float) -> None:
        self.horizon = check_horizon(horizon)
        self.reset(policy)

    def reset(self, policy: nn.Module) -> None:
        """Start the average again at ``policy``'s current weights (a new stage, a new model)."""
        self.policy = policy
        state = policy.state_dict()
        #: The names of the averaged tensors, in ``state_dict`` order.
        self.names: List[str] = [name for name, tensor in state.items() if torch.is_floating_point(tensor)]
        # The policy's own tensors (they share its storage; optimisers, target updates and the
        # input normaliser all change them in place).
        self._live = [state[name] for name in self.names]
        self._average = [tensor.detach().clone() for tensor in self._live]

    @property
    def average(self) -> Dict[str, torch.Tensor]:
        """The averaged tensors by ``state_dict`` name."""
        return dict(zip(self.names, self._average))

    def update(self, steps: int = 1) -> None:
        """Fold in the current weights for ``steps`` env steps (``steps`` parallel envs
        stepped once: the weights were the same for all of them)."""
        with torch.no_grad():
            torch._foreach_lerp_(self._average, self._live, 1.0 - math.exp(-steps / self.horizon))

    @contextmanager
    def swapped_in(self) -> Iterator[None]:
        """Within the block the policy holds the average; afterwards its own tensors again,
        bit for bit (also when the block raises)."""
        kept = [tensor.detach().clone() for tensor in self._live]
        with torch.no_grad():
            torch._foreach_copy_(self._live, self._average)
        try:
            yield
        finally:
            with torch.no_grad():
                torch._foreach_copy_(self._live, kept)

    def load_policy_state(self, state: Dict[str, torch.Tensor]) -> None:
        """Take the average from a saved policy ``state_dict`` (a checkpoint's
        ``ema_model.zip``).

        :raises ValueError: when its tensors are not this policy's (naming the first that differs)
        """
        for name, tensor in zip(self.names, self._average):
            if name not in state or state[name].shape != tensor.shape:
                found = "missing" if name not in state else f"of shape {tuple(state[name].shape)}"
                raise ValueError(f"the saved EMA does not fit the policy: {name} is {found}, not {tuple(tensor.shape)}")
        with torch.no_grad():
            for name, tensor in zip(self.names, self._average):
                tensor.copy_(state[name])

    def __repr__(self) -> str:
        return f"{type(self).__name__}(horizon={self.horizon:g}, tensors={len(self.names)})"
