r"""Function-preserving widening of the MLP heads: a trained policy's weights in a network
whose ``net_arch`` has more units per layer, computing exactly what it computed before.

A chain of linear layers with elementwise activations between them,
:math:`h_{l+1} = \sigma(W_l h_l + b_l)`, grows from :math:`d_l` to :math:`d'_l \ge d_l`
units per layer.  The old weights fill the leading block of each new matrix; a weight from a
new unit into an old one is 0; the rest (the new units' own weights and biases) keeps the
new network's initial values:

.. math::

    W'_l = \begin{pmatrix} W_l & 0 \\ R & R \end{pmatrix}, \qquad
    b'_l = \begin{pmatrix} b_l \\ b_0 \end{pmatrix}

(rows: outputs; :math:`R`: initial values).  The old units then see exactly their old
inputs, and the outputs (whose number does not change) see the old units only, so the
widened network's outputs equal the old ones; the zero weights take gradients from the
first step on (the new units' activations are not 0), so the new units start learning at
once.  The same holds for the ``K`` stacked critics of an
:class:`~sb3_blocks.models.layers.EnsembleLinear` (weights ``(K, in, out)``).

Adam's moments follow: the old entries keep theirs; a new entry starts with a first moment
of 0 and, as its second moment, the mean of the old entries' second moments in that tensor,
so that its first steps are as large as the old entries' (with a second moment of 0 and the
step count of a long run, Adam's bias correction is ~1 and a new entry's first steps would
be 3-6 times the learning rate).

Only the weights of ``nn.Linear`` and ``EnsembleLinear`` layers may grow, and only in their
input and output sizes: any other change (the graph network's width, a layer more, another
number of critics) is refused, since nothing else here is shown to keep the function.
"""

from __future__ import annotations

from typing import Dict, List, Optional, Tuple

import torch
from torch import Tensor, nn

from sb3_blocks.models.layers import EnsembleLinear


def _output_dim(module: nn.Module, name: str) -> Optional[int]:
    """The dimension of parameter ``name`` of ``module`` that indexes the layer's outputs, or
    None where the module is not a linear layer."""
    if isinstance(module, nn.Linear):
        return 0 if name == "weight" else -1
    if isinstance(module, EnsembleLinear):
        return 2 if name == "weight" else 1
    return None


def _grown(source: Tuple[int, ...], target: Tuple[int, ...]) -> bool:
    return len(source) == len(target) and all(s <= t for s, t in zip(source, target)) and source != target


def widened_parameters(source: nn.Module, target: nn.Module) -> Dict[str, int]:
    """The parameters of ``target`` that are wider than ``source``'s, with the dimension of
    each that indexes its layer's outputs.

    :param source: the trained module
    :param target: a module of the same structure with wider (or equal) linear layers
    :return: ``{name: output dimension}``, empty when every shape is equal
    :raises ValueError: for a shape that differs otherwise (narrower, not a linear layer's
        parameter, or another ensemble size), naming the parameter
    """
    modules = dict(target.named_modules())
    source_shapes = {name: tuple(p.shape) for name, p in source.state_dict().items()}
    widened: Dict[str, int] = {}
    for name, value in target.state_dict().items():
        old = source_shapes.get(name)
        if old is None or old == tuple(value.shape):
            continue
        owner, _, leaf = name.rpartition(".")
        dim = _output_dim(modules.get(owner, nn.Identity()), leaf)
        ensemble_ok = not isinstance(modules.get(owner), EnsembleLinear) or old[0] == value.shape[0]
        if dim is None or not _grown(old, tuple(value.shape)) or not ensemble_ok:
            raise ValueError(
                f"cannot widen {name} from {list(old)} to {list(value.shape)}: only the MLP heads' linear layers "
                "may grow (a larger net_arch); the graph network, the number of layers and of critics must match"
            )
        widened[name] = dim % value.dim()
    return widened


def _keep_mask(old: Tuple[int, ...], new: Tensor, output_dim: int) -> Tuple[Tuple[slice, ...], Tensor]:
    """The leading block that holds the old values, and a mask of the new entries that feed an
    old output (those are set to 0)."""
    block = tuple(slice(0, size) for size in old)
    zero = torch.zeros(new.shape, dtype=torch.bool, device=new.device)
    index: List[slice] = [slice(None)] * new.dim()
    index[output_dim] = slice(0, old[output_dim])
    zero[tuple(index)] = True
    zero[block] = False
    return block, zero


def widen_state_dict(source: nn.Module, target: nn.Module) -> Dict[str, Tensor]:
    """``source``'s state dict, widened to ``target``'s shapes (the module docstring's rule);
    ``target``'s own values fill the new units' entries.

    :param source: the trained module
    :param target: the module that will load the result (its initial values are read)
    :return: a state dict for ``target.load_state_dict``
    :raises ValueError: see :func:`widened_parameters`
    """
    widened = widened_parameters(source, target)
    state = source.state_dict()
    result = dict(state)
    target_state = target.state_dict()
    for name, dim in widened.items():
        value = target_state[name].detach().clone()
        block, zero = _keep_mask(tuple(state[name].shape), value, dim)
        value[block] = state[name]
        value[zero] = 0.0
        result[name] = value
    return result


def widen_moments(
    moments: Dict[str, Tensor], old_shape: Tuple[int, ...], new_shape: Tuple[int, ...]
) -> Dict[str, Tensor]:
    """One parameter's Adam state, widened: ``exp_avg`` 0 and ``exp_avg_sq`` the old entries'
    mean in the new entries (``max_exp_avg_sq`` likewise); ``step`` as it was.

    :param moments: the optimizer state of the parameter (``step``, ``exp_avg``, ...)
    :param old_shape: the parameter's shape in the source
    :param new_shape: its shape in the target
    :return: a new state dict for the widened parameter
    """
    block = tuple(slice(0, size) for size in old_shape)
    result: Dict[str, Tensor] = {}
    for key, value in moments.items():
        if not isinstance(value, Tensor) or tuple(value.shape) != tuple(old_shape):
            result[key] = value
            continue
        fill = 0.0 if key == "exp_avg" else float(value.mean())
        grown = torch.full(new_shape, fill, dtype=value.dtype, device=value.device)
        grown[block] = value
        result[key] = grown
    return result
