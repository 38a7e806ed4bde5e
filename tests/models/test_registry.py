"""The network registry: settings read from each class's signature, checked once, passed on unchanged."""

from __future__ import annotations

import inspect
from typing import Optional

import pytest
import torch
from torch import Tensor, nn

from sb3_blocks.envs import FetchBlockConstructionEnv
from sb3_blocks.models import GRAPH_KWARGS, GraphFeaturesExtractor, registry
from sb3_blocks.models.layers import EnsembleLinear
from sb3_blocks.models.registry import NETWORK_CLASSES, NETWORKS, make_graph_network, network_keywords
from sb3_blocks.training.config import with_network

torch.set_num_threads(1)


class SumNetwork(nn.Module):
    """A new core for the tests: embed every node, sum the real ones."""

    def __init__(self, in_channels: int, embed_dim: int = 64, scale: float = 1.0, n_ensemble: int = 1) -> None:
        super().__init__()
        self.embed_dim = embed_dim
        self.scale = scale
        self.embed = EnsembleLinear(in_channels, embed_dim, n_ensemble)

    def forward(self, x: Tensor, mask: Optional[Tensor] = None) -> Tensor:
        h = self.embed(x if x.dim() == 4 else x.unsqueeze(0))
        if mask is not None:
            h = h * mask[None, :, :, None].to(h.dtype)
        return self.scale * h.sum(dim=2)


def test_keywords_are_the_signature_of_each_class_without_what_the_callers_provide():
    for network in NETWORKS:
        own = [n for n in inspect.signature(NETWORK_CLASSES[network].__init__).parameters if n != "self"]
        expected = [n for n in own if n not in ("in_channels", "n_nodes", "n_ensemble")]
        assert list(network_keywords(network)) == expected + (["backend"] if network == "gatv2" else []), network
    for network in NETWORKS:
        assert set(network_keywords(network)) <= set(GRAPH_KWARGS), network
    assert {"network", "normalize_input", "heads", "residual", "rho_layers", "readout", "mlp_layers"} <= set(
        GRAPH_KWARGS
    )


def test_n_nodes_goes_only_to_the_cores_that_take_it():
    assert make_graph_network(28, network="mlp", n_nodes=3, embed_dim=8).n_nodes == 3
    # The other cores do not take it: passing it changes nothing and raises nothing.
    torch.manual_seed(0)
    a = make_graph_network(28, network="deepset", n_nodes=3, embed_dim=8)
    torch.manual_seed(0)
    b = make_graph_network(28, network="deepset", embed_dim=8)
    x = torch.randn(2, 3, 28)
    torch.testing.assert_close(a(x), b(x), rtol=0, atol=0)


def test_a_new_core_is_picked_up_from_its_signature_by_the_extractor_and_the_cli_switch(monkeypatch):
    monkeypatch.setitem(registry.NETWORK_CLASSES, "sum", SumNetwork)
    monkeypatch.setattr(registry, "NETWORKS", (*registry.NETWORKS, "sum"))
    monkeypatch.setattr("sb3_blocks.models.extractors.NETWORKS", registry.NETWORKS)
    monkeypatch.setattr("sb3_blocks.models.NETWORKS", registry.NETWORKS)
    assert network_keywords("sum") == ("embed_dim", "scale")
    space = FetchBlockConstructionEnv(n_blocks=2).observation_space
    extractor = GraphFeaturesExtractor(space, network="sum", embed_dim=8, scale=0.5)
    assert isinstance(extractor.gnn, SumNetwork) and extractor.gnn.scale == 0.5  # passed on unchanged
    with pytest.raises(
        ValueError, match=r"heads=2 does not apply to network='sum'; its keyword arguments: embed_dim, scale"
    ):
        GraphFeaturesExtractor(space, network="sum", heads=2)
    with pytest.raises(ValueError, match=r"unknown keyword argument\(s\) \['scal'\] for network='sum'"):
        GraphFeaturesExtractor(space, network="sum", scal=2)
    kept, dropped = GraphFeaturesExtractor.keywords_for("sum", dict(heads=4, scale=2.0, normalize_input=True))
    assert kept == dict(scale=2.0, normalize_input=True, network="sum") and dropped == dict(heads=4)
    entry = dict(policy="GraphPolicy", policy_kwargs=dict(features_extractor_kwargs=dict(heads=2, embed_dim=8)))
    with pytest.warns(UserWarning, match=r"network 'sum' does not take heads=2"):
        switched = with_network(entry, "sum")
    assert switched["policy_kwargs"]["features_extractor_kwargs"] == dict(embed_dim=8, network="sum")


def test_gatv2_settings_are_refused_by_other_cores_even_at_their_default():
    # No setting is silently ignored: GATv2's heads=4 (its default) means nothing to DeepSet.
    space = FetchBlockConstructionEnv(n_blocks=2).observation_space
    with pytest.raises(ValueError, match="heads=4 does not apply to network='deepset'"):
        GraphFeaturesExtractor(space, network="deepset", heads=4)
