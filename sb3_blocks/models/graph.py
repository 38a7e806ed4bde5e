r"""From a FetchBlockConstruction observation to a graph of blocks.

With ``M`` block slots, the Dict observation holds

.. math::

    o = [\,r \in \mathbb{R}^{10},\; b_1, \dots, b_M \in \mathbb{R}^{15}\,],\qquad
    g = [\,g_1, \dots, g_M \in \mathbb{R}^{3},\; g_{M+1} \in \mathbb{R}^{3}\,]

(``observation`` and ``desired_goal``), and the graph has one node per block slot:

.. math::

    X_i = [\,r \,\|\, b_i \,\|\, g_i\,] \in \mathbb{R}^{28}, \qquad i = 1, \dots, M,

optionally followed by the action, :math:`[X_i \,\|\, a]` (the critics' nodes).  The last
goal slot :math:`g_{M+1}` (the gripper's, relabelled by HER) is dropped.  ``M`` is inferred
from the spaces, :math:`M = (\dim o - 10) / 15`.

The edges are those of a complete graph with self loops over the real nodes of one sample,
:math:`\mathcal{E} = \{(j, i) : m_i = m_j = 1\}`, where ``m`` is the ``block_mask`` of the
padded (``max_blocks``) observations and all ones otherwise.  The dense layers of
:mod:`sb3_blocks.models.extractors` use the mask directly; :func:`batched_edge_index` gives
the same graph as a PyG disjoint union (one graph per sample, padded nodes removed).
"""

from __future__ import annotations

from typing import Dict, Mapping, Optional, Tuple

import torch
from gymnasium import spaces
from torch import Tensor, nn

from sb3_blocks.envs.layout import BLOCK_OBS_DIM, BLOCK_VELOCITIES, GOAL_DIM, ROBOT_OBS_DIM, ROBOT_VELOCITIES, goal_dim

#: Robot part of ``observation`` (:mod:`sb3_blocks.envs.layout`).
ROBOT_DIM = ROBOT_OBS_DIM
#: Per-block part of ``observation``.
BLOCK_DIM = BLOCK_OBS_DIM
#: Size of one node, ``[robot, block i, goal i]``.
NODE_DIM = ROBOT_DIM + BLOCK_DIM + GOAL_DIM
#: The node channels that hold velocities (the robot's, then the block's).
VELOCITY_CHANNELS = (*ROBOT_VELOCITIES, *(ROBOT_DIM + i for i in BLOCK_VELOCITIES))
#: Keys every FetchBlockConstruction observation has (``block_mask`` is optional).
REQUIRED_KEYS = ("observation", "achieved_goal", "desired_goal")
MASK_KEY = "block_mask"


def _flat_dim(space: spaces.Space, key: str) -> int:
    if not isinstance(space, spaces.Box) or len(space.shape) != 1:
        raise ValueError(f"observation_space[{key!r}] must be a 1-d Box, got {space}")
    return int(space.shape[0])


def block_slots(observation_space: spaces.Space) -> Tuple[int, bool]:
    """Number of block slots ``M`` and whether the observations are padded (have ``block_mask``).

    :param observation_space: the Dict space of a FetchBlockConstruction env
    :raises ValueError: if the space is not a FetchBlockConstruction Dict: missing keys
        (``observation``, ``achieved_goal``, ``desired_goal``, optionally ``block_mask``),
        or sizes that do not fit ``10 + 15 M``, ``3 M + 3`` and ``M``
    """
    expected = ", ".join(REQUIRED_KEYS) + f" (and optionally {MASK_KEY})"
    if not isinstance(observation_space, spaces.Dict):
        raise ValueError(
            f"expected a FetchBlockConstruction Dict observation space with keys {expected}, "
            f"got {type(observation_space).__name__}"
        )
    keys = set(observation_space.spaces)
    missing = [key for key in REQUIRED_KEYS if key not in keys]
    extra = sorted(keys - set(REQUIRED_KEYS) - {MASK_KEY})
    if missing or extra:
        raise ValueError(
            f"expected a FetchBlockConstruction Dict observation space with keys {expected}; "
            f"missing {missing}, unexpected {extra}"
        )
    obs_dim = _flat_dim(observation_space["observation"], "observation")
    n_slots, rest = divmod(obs_dim - ROBOT_DIM, BLOCK_DIM)
    if obs_dim <= ROBOT_DIM or rest:
        raise ValueError(
            f"observation has {obs_dim} entries; a FetchBlockConstruction observation has "
            f"{ROBOT_DIM} + {BLOCK_DIM} M entries for M >= 1 blocks"
        )
    for key in ("achieved_goal", "desired_goal"):
        dim = _flat_dim(observation_space[key], key)
        if dim != goal_dim(n_slots):
            raise ValueError(
                f"{key} has {dim} entries, expected 3 M + 3 = {goal_dim(n_slots)} "
                f"for the M = {n_slots} blocks of the observation"
            )
    padded = MASK_KEY in keys
    mask_dim = _flat_dim(observation_space[MASK_KEY], MASK_KEY) if padded else n_slots
    if mask_dim != n_slots:
        raise ValueError(f"block_mask has {mask_dim} entries, expected M = {n_slots}")
    return n_slots, padded


class RunningNormalizer(nn.Module):
    r"""Standardise each channel with statistics of the inputs seen in training mode.

    .. math::
        y = \operatorname{clip}\big((x - \mu) / \max(\sigma, \epsilon),\; -c,\; c\big)

    :math:`\mu, \sigma^2` are the mean and variance of every row seen while the module is in
    training mode, merged batch by batch (Chan et al.'s parallel update), as HER's input
    normaliser does; in evaluation mode they are only read.  Before the first update
    (``running_count == 0``) the transform is the identity, then clipped.  The statistics are
    float64 buffers named ``running_*``: they are saved in the state dict, and SB3 copies them
    from a network to its target network at every update, as it does batch-norm statistics.

    :param channels: size of the last input dimension
    :param eps: floor of :math:`\sigma` (0.01, as HER), so that a nearly constant channel is
        not blown up
    :param clip: bound :math:`c` of the output (5, as HER)

    Shapes:
        - **input:** ``(..., channels)``, and optionally a bool ``mask`` of the leading
          dimensions: the rows that update the statistics (all rows if ``None``)
        - **output:** same shape as the input
    """

    running_mean: Tensor
    running_var: Tensor
    running_count: Tensor

    def __init__(self, channels: int, eps: float = 0.01, clip: float = 5.0) -> None:
        super().__init__()
        if channels < 1 or not eps > 0 or not clip > 0:
            raise ValueError(f"need channels >= 1, eps > 0 and clip > 0; got {channels}, {eps}, {clip}")
        self.channels, self.eps, self.clip = int(channels), float(eps), float(clip)
        self.register_buffer("running_mean", torch.zeros(self.channels, dtype=torch.float64))
        self.register_buffer("running_var", torch.ones(self.channels, dtype=torch.float64))
        self.register_buffer("running_count", torch.zeros((), dtype=torch.float64))

    def reset_parameters(self) -> None:
        """Forget the statistics (back to the identity)."""
        self.running_mean.zero_()
        self.running_var.fill_(1.0)
        self.running_count.zero_()

    @torch.no_grad()
    def update(self, rows: Tensor) -> None:
        """Merge the statistics of ``rows`` ``(K, channels)`` into the running ones (in place,
        so that references held by SB3's target-network copy stay valid)."""
        if rows.shape[-1] != self.channels:
            raise ValueError(f"expected rows with {self.channels} channels, got shape {tuple(rows.shape)}")
        rows = rows.reshape(-1, self.channels).to(torch.float64)
        n_new = rows.shape[0]
        if n_new == 0:
            return
        batch_mean = rows.mean(0)
        centred = rows - batch_mean
        # two passes, as Tensor.var, but ~5x faster than its column-wise reduction here
        batch_var = (centred * centred).mean(0)
        count = self.running_count
        total = count + n_new
        delta = batch_mean - self.running_mean
        m2 = self.running_var * count + batch_var * n_new + delta.square() * (count * n_new / total)
        self.running_mean.add_(delta * (n_new / total))
        self.running_var.copy_(m2 / total)
        self.running_count.copy_(total)

    def forward(self, x: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        if self.training:
            self.update(x if mask is None else x[mask])
        mean = self.running_mean.to(x.dtype)
        std = self.running_var.sqrt().clamp_min(self.eps).to(x.dtype)
        return ((x - mean) / std).clamp(-self.clip, self.clip)

    def extra_repr(self) -> str:
        return f"{self.channels}, eps={self.eps}, clip={self.clip}, count={int(self.running_count.item())}"


class BlockGraph(nn.Module):
    r"""Node features and mask of the block graph, :math:`X_i = [r \| b_i \| g_i (\| a)]`.

    No parameters; a module so that it moves and saves with the networks that use it.  With
    ``normalize=True`` the 28 state channels of the nodes (not the action, already in
    ``[-1, 1]``) go through a :class:`RunningNormalizer` shared by all nodes, so the statistics
    do not depend on ``M`` or on the order of the blocks; padded nodes neither update nor use
    them (they are masked downstream).

    :param observation_space: the Dict space of a FetchBlockConstruction env (any ``M``,
        padded or not)
    :param action_dim: if > 0, :meth:`forward` expects an action and appends it to every node
    :param normalize: standardise the node features with running statistics (off: Table 2's
        "Input normalization: None")
    :param ignore_velocities: zero the velocity channels (:data:`VELOCITY_CHANNELS`) of every
        node, so that the network sees positions only (the velocities carry the previous
        action, which an imitating student can learn to copy; the script's clone did worse
        without them, BENCHMARKS.md, forty-ninth session); off by default

    Shapes:
        - **input:** a dict of float tensors ``observation (B, 10 + 15 M)``,
          ``desired_goal (B, 3 M + 3)``, optionally ``block_mask (B, M)``;
          action ``(B, action_dim)``
        - **output:** nodes ``(B, M, 28 + action_dim)`` and a bool mask ``(B, M)`` of the real
          nodes, or ``None`` when the observations are not padded (every node is real)
    """

    keep: Tensor

    def __init__(
        self,
        observation_space: spaces.Space,
        action_dim: int = 0,
        normalize: bool = False,
        ignore_velocities: bool = False,
    ) -> None:
        super().__init__()
        self.n_slots, self.padded = block_slots(observation_space)
        self.action_dim = int(action_dim)
        self.node_dim = NODE_DIM + self.action_dim
        self.normalizer = RunningNormalizer(NODE_DIM) if normalize else None
        self.ignore_velocities = bool(ignore_velocities)
        keep = torch.ones(NODE_DIM)
        keep[list(VELOCITY_CHANNELS)] = 0.0
        # not saved: a state dict is the same with and without the option
        self.register_buffer("keep", keep, persistent=False)

    def forward(self, obs: Mapping[str, Tensor], action: Optional[Tensor] = None) -> Tuple[Tensor, Optional[Tensor]]:
        """:param obs: observation batch (see the class docstring)
        :param action: ``(B, action_dim)``, required iff ``action_dim > 0``
        :return: ``(nodes, mask)``
        """
        state = obs["observation"]
        batch, m = state.shape[0], self.n_slots
        mask = obs[MASK_KEY] > 0.5 if self.padded else None
        parts = [
            state[:, None, :ROBOT_DIM].expand(batch, m, ROBOT_DIM),
            state[:, ROBOT_DIM:].reshape(batch, m, BLOCK_DIM),
            obs["desired_goal"][:, : GOAL_DIM * m].reshape(batch, m, GOAL_DIM),
        ]
        if self.ignore_velocities:
            parts = [torch.cat(parts, dim=-1) * self.keep.to(state.dtype)]
        if self.normalizer is not None:
            parts = [self.normalizer(torch.cat(parts, dim=-1), mask)]
        if self.action_dim:
            if action is None or action.shape[-1] != self.action_dim:
                got = None if action is None else tuple(action.shape)
                raise ValueError(f"expected an action of shape (B, {self.action_dim}), got {got}")
            parts.append(action[:, None, :].expand(batch, m, self.action_dim).to(state.dtype))
        elif action is not None:
            raise ValueError("this BlockGraph was built with action_dim=0 but received an action")
        nodes = torch.cat(parts, dim=-1)
        return nodes, mask

    def extra_repr(self) -> str:
        velocities = ", ignore_velocities=True" if self.ignore_velocities else ""
        return f"n_slots={self.n_slots}, padded={self.padded}, node_dim={self.node_dim}{velocities}"


_EDGE_CACHE: Dict[Tuple[int, int, str], Tensor] = {}


def complete_edge_index(n_nodes: int, n_graphs: int = 1, device: torch.device | str = "cpu") -> Tensor:
    """Edges ``(2, n_graphs n^2)`` (sources, targets) of ``n_graphs`` disjoint complete graphs
    with self loops on ``n_nodes`` nodes each; graph ``k`` holds nodes ``k n .. k n + n - 1``.

    Cached per ``(n_nodes, n_graphs, device)``: the unpadded case builds no index after the
    first call.
    """
    key = (int(n_nodes), int(n_graphs), str(torch.device(device)))
    cached = _EDGE_CACHE.get(key)
    if cached is None:
        local = torch.arange(n_nodes, device=device)
        src = local.repeat(n_nodes)  # j, varying fastest
        dst = local.repeat_interleave(n_nodes)  # i
        offsets = (torch.arange(n_graphs, device=device) * n_nodes)[:, None]
        cached = torch.stack([(src + offsets).reshape(-1), (dst + offsets).reshape(-1)])
        if len(_EDGE_CACHE) > 256:
            _EDGE_CACHE.clear()
        _EDGE_CACHE[key] = cached
    return cached


def batched_edge_index(nodes: Tensor, mask: Optional[Tensor] = None) -> Tuple[Tensor, Tensor, Tensor]:
    """The batch of block graphs as one PyG disjoint union, padded nodes removed.

    :param nodes: ``(B, M, F)``
    :param mask: ``(B, M)`` bool of the real nodes, or ``None`` (all real)
    :return: ``x (R, F)`` (the real nodes, sample-major), ``edge_index (2, E)`` of the
        complete graphs with self loops within each sample, and ``batch (R,)`` (the sample of
        each node); ``R = mask.sum()``
    """
    batch_size, m, _ = nodes.shape
    device = nodes.device
    if mask is None:
        x = nodes.reshape(batch_size * m, -1)
        edge_index = complete_edge_index(m, batch_size, device)
        batch = torch.arange(batch_size, device=device).repeat_interleave(m)
        return x, edge_index, batch
    flat_mask = mask.reshape(-1)
    full = complete_edge_index(m, batch_size, device)
    keep = flat_mask[full[0]] & flat_mask[full[1]]
    new_id = torch.cumsum(flat_mask.long(), 0) - 1  # index among the real nodes
    edge_index = new_id[full[:, keep]]
    x = nodes.reshape(batch_size * m, -1)[flat_mask]
    batch = torch.arange(batch_size, device=device).repeat_interleave(m)[flat_mask]
    return x, edge_index, batch
