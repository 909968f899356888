"""The Linear-ReLU stack both policies' heads are made of."""

from torch import nn


def mlp(in_dim: int, hidden_dims: list[int], out_dim: int) -> nn.Sequential:
    """Linear-ReLU stack (VQ-BeT's head MLP; the authors' Dropout(0) layers omitted)."""
    layers: list[nn.Module] = []
    for hidden in hidden_dims:
        layers += [nn.Linear(in_dim, hidden), nn.ReLU()]
        in_dim = hidden
    layers.append(nn.Linear(in_dim, out_dim))
    return nn.Sequential(*layers)
