"""Ensembles (field components): ``K`` independent NeRFs evaluated as one.

A member's tri-plane is one entry of a stacked plane tensor and its MLPs one slice of stacked
weights, so one ``grid_sample`` and one batched matrix product serve every member: where a
step of one small NeRF is mostly kernel launches (a GPU), ``K`` members cost about one. The
members share nothing but the shapes; gradients and Adam steps stay each member's own.

Points arrive member-major, ``(K * M, 3)`` with member ``k``'s ``M`` points in rows
``k * M`` to ``(k + 1) * M - 1``, which is what :class:`soac.nerf.renderer.VolumeRenderer`
hands its fields when every member renders the same number of rays, the rays of member ``k``
in block ``k``: so an ensemble renders through the renderer unchanged
(:class:`EnsembleRenderer`, made by :func:`stack_renderers`), and gives each member back as a
plain renderer (:meth:`EnsembleRenderer.member`).
"""

from __future__ import annotations

import copy
from typing import Any

import torch
from torch import nn

from soac.nerf.encoding import _PAIRS, TriPlaneEncoding, _LevelWeighted, plane_features
from soac.nerf.field import DensityField, RadianceField, density_activation
from soac.nerf.renderer import RenderOutput, VolumeRenderer


def _members(x: torch.Tensor, k: int, name: str) -> torch.Tensor:
    """``(K * M, C)`` member-major rows as ``(K, M, C)``, refused where ``K`` does not
    divide them."""
    if x.dim() != 2 or x.shape[0] % k:
        raise ValueError(f"{name}: expected ({k} * M, C) member-major rows, got {tuple(x.shape)}")
    return x.view(k, x.shape[0] // k, x.shape[1])


class StackedLinear(nn.Module):
    """``K`` independent ``nn.Linear`` layers: ``(K, M, in)`` to ``(K, M, out)``."""

    def __init__(self, layers: list[nn.Linear]) -> None:
        super().__init__()
        self.weight = nn.Parameter(torch.stack([lin.weight.detach() for lin in layers]))
        """``(K, out, in)``"""
        self.bias = nn.Parameter(torch.stack([lin.bias.detach() for lin in layers])[:, None])
        """``(K, 1, out)``"""

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return torch.baddbmm(self.bias, x, self.weight.transpose(1, 2))


def _stack_mlp(nets: list[nn.Sequential]) -> nn.Sequential:
    """The same layers as each of ``nets`` (Linear and ReLU), stacked."""
    layers: list[nn.Module] = []
    for i, layer in enumerate(nets[0]):
        if isinstance(layer, nn.Linear):
            layers.append(StackedLinear([net[i] for net in nets]))  # type: ignore[misc]
        elif isinstance(layer, nn.ReLU):
            layers.append(nn.ReLU())
        else:
            raise TypeError(f"stacked MLP: no stacked form of {type(layer).__name__}")
    return nn.Sequential(*layers)


class StackedTriPlane(_LevelWeighted):
    """``K`` tri-plane encodings of one shape: ``(K * M, 3)`` member-major points in
    ``[-1, 1]^3`` to ``(K, M, levels * features)``.

    Args:
        encodings: the members, alike in resolutions, features and combination.
    """

    def __init__(self, encodings: list[TriPlaneEncoding]) -> None:
        super().__init__()
        first = encodings[0]
        if any(
            (e.resolutions, e.features, e.combine)
            != (first.resolutions, first.features, first.combine)
            or [p.shape for p in e.planes] != [p.shape for p in first.planes]
            for e in encodings
        ):
            raise ValueError("stacked tri-plane: the members differ in shape")
        self.members = len(encodings)
        self.resolutions = first.resolutions
        self.features = first.features
        self.combine = first.combine
        self._init_level_weights(len(first.resolutions))
        self.planes = nn.ParameterList(
            nn.Parameter(torch.cat([e.planes[i].detach() for e in encodings]))
            for i in range(len(first.planes))
        )

    @property
    def out_dim(self) -> int:
        return len(self.resolutions) * self.features

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        pts = _members(x, self.members, "StackedTriPlane")
        if pts.shape[-1] != 3:
            raise ValueError(f"StackedTriPlane: expected points (.., 3), got {tuple(x.shape)}")
        k, m = pts.shape[:2]
        # One batch entry per member: grid_sample looks every member up in its own planes.
        grids = [
            torch.stack([pts[..., a], pts[..., b]], dim=-1).view(k, m, 1, 2) for a, b in _PAIRS
        ]
        feats = plane_features(list(self.planes), grids, self)  # (K, out_dim, M, 1)
        return feats[..., 0].transpose(1, 2)


class StackedRadianceField(nn.Module):
    """``K`` :class:`soac.nerf.field.RadianceField` members: ``(K * M, 3)`` member-major
    points to ``(K * M,)`` density and ``(K * M, 3)`` colour."""

    def __init__(self, fields: list[RadianceField]) -> None:
        super().__init__()
        self.members = len(fields)
        self.encoding = StackedTriPlane([f.encoding for f in fields])  # type: ignore[misc]
        self.density_net = _stack_mlp([f.density_net for f in fields])
        self.color_net = _stack_mlp([f.color_net for f in fields])

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.density_net(self.encoding(x))  # (K, M, 1 + geo)
        sigma = density_activation(h[..., 0]).reshape(-1)
        rgb = torch.sigmoid(self.color_net(h[..., 1:])).reshape(-1, 3)
        return sigma, rgb


class StackedDensityField(nn.Module):
    """``K`` :class:`soac.nerf.field.DensityField` members (proposal fields)."""

    def __init__(self, fields: list[DensityField]) -> None:
        super().__init__()
        self.members = len(fields)
        self.encoding = StackedTriPlane([f.encoding for f in fields])  # type: ignore[misc]
        self.net = _stack_mlp([f.net for f in fields])

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        return density_activation(self.net(self.encoding(x))[..., 0]).reshape(-1)


def stackable(renderers: list[VolumeRenderer]) -> bool:
    """Whether ``renderers`` can be stacked: tri-plane fields of one shape."""
    return all(
        isinstance(enc, TriPlaneEncoding)
        for r in renderers
        for enc in [r.field.encoding, *(p.encoding for p in r.proposals)]
    )


class EnsembleRenderer(VolumeRenderer):
    """A :class:`soac.nerf.renderer.VolumeRenderer` over stacked fields: it renders
    ``members * R`` member-major rays, member ``k``'s in block ``k``, each through its own
    member. Built by :func:`stack_renderers`."""

    def __init__(self, renderers: list[VolumeRenderer]) -> None:
        first = renderers[0]
        super().__init__(
            StackedRadianceField([r.field for r in renderers]),  # type: ignore[misc]
            [
                StackedDensityField([r.proposals[i] for r in renderers])  # type: ignore[misc]
                for i in range(len(first.proposals))
            ],
            first.box,
            first.spacing,
            first.proposal_samples,
            first.fine_samples,
        )
        self.members = len(renderers)
        self.anneal = first.anneal
        # A list, not a submodule: its weights are no parameters of the ensemble.
        self._template = [copy.deepcopy(first)]

    def forward(self, origins: torch.Tensor, dirs: torch.Tensor, **kw: Any) -> RenderOutput:
        """As :meth:`VolumeRenderer.forward`, the rays ``(members * R, 3)`` member-major."""
        if origins.dim() != 2 or origins.shape[0] % self.members:
            raise ValueError(
                f"ensemble of {self.members}: expected ({self.members} * R, 3) member-major "
                f"rays, got {tuple(origins.shape)}"
            )
        return super().forward(origins, dirs, **kw)

    def member(self, k: int) -> VolumeRenderer:
        """Member ``k`` as a plain renderer of its own, its weights copied."""
        if not 0 <= k < self.members:
            raise IndexError(f"member {k}: the ensemble has {self.members}")
        out = copy.deepcopy(self._template[0])
        stacked = dict(self.named_parameters())
        with torch.no_grad():
            for name, p in out.named_parameters():
                p.copy_(stacked[name][k].reshape(p.shape))
        out.anneal = self.anneal
        return out


def stack_renderers(renderers: list[VolumeRenderer]) -> EnsembleRenderer:
    """One ensemble over ``renderers`` (alike but for their weights), their weights copied."""
    if not stackable(renderers):
        raise ValueError("stack_renderers: only tri-plane fields of one shape stack")
    return EnsembleRenderer(renderers).to(next(renderers[0].parameters()).device)
