"""Relational networks for FetchBlockConstruction on Stable-Baselines3 (Azize 2021, section 5.2).

* :class:`GraphFeaturesExtractor`: a ``BaseFeaturesExtractor`` for any SB3 algorithm
  (``policy_kwargs=dict(features_extractor_class=GraphFeaturesExtractor)``).
* ``network="deepset" | "mhsa" | "graph_network" | "mlp"`` (extractor / policy keyword):
  the ablations of :mod:`sb3_blocks.models.relational` in place of GATv2.
* :class:`GraphSACPolicy`: SAC policy with a graph actor and graph critics (action in every
  node); ``SAC(GraphSACPolicy, env, ...)``, or ``GraphSAC("GraphPolicy", env, ...)``:
  :class:`GraphSAC` (:mod:`sb3_blocks.models.sac`) is SB3's SAC with a leaner gradient step
  (same updates) and the short name (SB3's own ``SAC.policy_aliases`` is left unchanged).
* :class:`GraphTD3Policy` / :class:`GraphTD3` (SB3's TD3, with :func:`normal_action_noise`
  for config files) and, where sb3-contrib is installed, :class:`GraphTQCPolicy` /
  :class:`GraphTQC` (quantile critics, :class:`GraphQuantileCritic`): the same graph actor
  and critics for TD3 and TQC, ``"GraphPolicy"`` as their short name.
* :mod:`sb3_blocks.models.kernels`: the fused numba CPU kernels of the GATv2 rounds
  (used automatically where numba is installed; :func:`use_attention_kernel` ``("torch")``
  switches them off).
"""

from sb3_blocks.models.extractors import GraphFeaturesExtractor
from sb3_blocks.models.gatv2 import DenseGATv2Conv, DenseGraphNetwork
from sb3_blocks.models.graph import (
    NODE_DIM,
    BlockGraph,
    RunningNormalizer,
    batched_edge_index,
    block_slots,
    complete_edge_index,
)
from sb3_blocks.models.kernels import attention_kernel, set_attention_kernel, use_attention_kernel
from sb3_blocks.models.layers import EnsembleLayerNorm, EnsembleLinear
from sb3_blocks.models.policies import (
    GRAPH_KWARGS,
    GraphContinuousCritic,
    GraphPolicy,
    GraphQNetwork,
    GraphSACPolicy,
)
from sb3_blocks.models.pooling import POOLINGS, DensePooling
from sb3_blocks.models.pyg import PyGGraphNetwork
from sb3_blocks.models.registry import (
    BACKENDS,
    NETWORK_CLASSES,
    NETWORK_KEYWORDS,
    NETWORKS,
    make_graph_network,
    network_keywords,
)
from sb3_blocks.models.relational import (
    DeepSetNetwork,
    GraphNetworkBlock,
    MLPNetwork,
    SelfAttentionBlock,
    SelfAttentionNetwork,
)
from sb3_blocks.models.sac import GraphSAC
from sb3_blocks.models.td3 import GraphTD3, GraphTD3Policy, normal_action_noise

__all__ = [
    "BACKENDS",
    "GRAPH_KWARGS",
    "NETWORKS",
    "NODE_DIM",
    "POOLINGS",
    "NETWORK_CLASSES",
    "NETWORK_KEYWORDS",
    "BlockGraph",
    "RunningNormalizer",
    "DeepSetNetwork",
    "DenseGATv2Conv",
    "DenseGraphNetwork",
    "DensePooling",
    "EnsembleLayerNorm",
    "EnsembleLinear",
    "GraphContinuousCritic",
    "GraphFeaturesExtractor",
    "GraphNetworkBlock",
    "GraphPolicy",
    "GraphQNetwork",
    "GraphSAC",
    "GraphSACPolicy",
    "MLPNetwork",
    "PyGGraphNetwork",
    "SelfAttentionBlock",
    "SelfAttentionNetwork",
    "attention_kernel",
    "batched_edge_index",
    "block_slots",
    "complete_edge_index",
    "make_graph_network",
    "network_keywords",
    "set_attention_kernel",
    "use_attention_kernel",
]
__all__ += ["GraphTD3", "GraphTD3Policy", "normal_action_noise"]

try:  # sb3-contrib is optional (the ``tqc`` extra)
    from sb3_blocks.models.tqc import GraphQuantileCritic, GraphTQC, GraphTQCPolicy
except ImportError:  # pragma: no cover - without sb3-contrib
    pass
else:
    __all__ += ["GraphQuantileCritic", "GraphTQC", "GraphTQCPolicy"]
