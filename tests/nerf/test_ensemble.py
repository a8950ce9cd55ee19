"""Ensembles: K NeRFs rendered as one give each member's own render, gradients and training."""

from __future__ import annotations

import pytest
import torch

from soac.nerf.encoding import HashGridEncoding, TriPlaneEncoding
from soac.nerf.ensemble import StackedTriPlane, stack_renderers, stackable
from soac.nerf.field import DensityField, RadianceField
from soac.nerf.renderer import VolumeRenderer
from soac.nerf.sampler import Spacing
from soac.nerf.scenebox import SceneBox

ASPECT = (2.0, 1.0, 0.5)


def _renderer(seed: int, encoding: str = "triplane") -> VolumeRenderer:
    torch.manual_seed(seed)

    def enc(res: tuple[int, ...], feat: int) -> torch.nn.Module:
        if encoding == "hashgrid":
            return HashGridEncoding(levels=2, log2_table=10, features=2)
        return TriPlaneEncoding(res, feat, ASPECT)

    box = SceneBox.around(torch.tensor([[0.0, 0.0, 0.0], [6.0, 0.0, 0.0]]), (4.0, 4.0, 2.0))
    return VolumeRenderer(
        RadianceField(enc((16, 32), 4), hidden=16),
        [DensityField(enc((8, 16), 2))],
        box,
        Spacing(0.2, 200.0, 8.0),
        (12,),
        6,
    )


def _rays(n: int, seed: int) -> tuple[torch.Tensor, torch.Tensor]:
    g = torch.Generator().manual_seed(seed)
    o = torch.rand(n, 3, generator=g) * torch.tensor([6.0, 1.0, 0.5])
    d = torch.nn.functional.normalize(torch.randn(n, 3, generator=g), dim=-1)
    return o, d


def test_each_member_renders_as_its_own_nerf_does() -> None:
    members = [_renderer(s) for s in (1, 2, 3)]
    ensemble = stack_renderers(members)
    rays = [_rays(40, s) for s in (10, 11, 12)]
    o = torch.cat([r[0] for r in rays])
    d = torch.cat([r[1] for r in rays])
    together = ensemble(o, d, train=False, interlevel=False)
    for k, (renderer, (ok, dk)) in enumerate(zip(members, rays, strict=True)):
        alone = renderer(ok, dk, train=False, interlevel=False)
        rows = slice(40 * k, 40 * (k + 1))
        assert torch.allclose(together.rgb[rows], alone.rgb, atol=1e-5)
        assert torch.allclose(together.depth[rows], alone.depth, atol=1e-4)
        assert torch.allclose(together.weights[rows], alone.weights, atol=1e-5)
    # The members differ: stacking kept each one's own weights.
    assert not torch.allclose(together.rgb[:40], together.rgb[40:80])


def test_each_member_gets_its_own_gradient_and_comes_back_unchanged() -> None:
    members = [_renderer(s) for s in (4, 5)]
    ensemble = stack_renderers(members)
    rays = [_rays(30, s) for s in (20, 21)]
    target = torch.rand(2, 30, 3, generator=torch.Generator().manual_seed(0))
    o = torch.cat([r[0] for r in rays])
    d = torch.cat([r[1] for r in rays])
    rgb = ensemble(o, d, train=False, interlevel=False).rgb.view(2, 30, 3)
    ((rgb - target) ** 2).sum().backward()
    stacked = dict(ensemble.named_parameters())
    for k, (renderer, (ok, dk)) in enumerate(zip(members, rays, strict=True)):
        out = renderer(ok, dk, train=False, interlevel=False)
        ((out.rgb - target[k]) ** 2).sum().backward()
        for name, p in renderer.named_parameters():
            g = stacked[name].grad
            if p.grad is None:  # the proposals: no proposal loss here
                assert g is None, name
                continue
            assert g is not None, name
            assert torch.allclose(g[k].reshape(p.shape), p.grad, atol=1e-5, rtol=1e-4), name
        back = ensemble.member(k)
        for name, p in back.named_parameters():
            assert torch.equal(p, dict(renderer.named_parameters())[name]), name
        again = back(ok, dk, train=False, interlevel=False)
        assert torch.allclose(again.rgb, out.rgb, atol=1e-6)


def test_what_cannot_be_stacked_is_refused() -> None:
    assert not stackable([_renderer(1, "hashgrid"), _renderer(2, "hashgrid")])
    with pytest.raises(ValueError, match="only tri-plane"):
        stack_renderers([_renderer(1, "hashgrid"), _renderer(2, "hashgrid")])
    with pytest.raises(ValueError, match="differ in shape"):
        StackedTriPlane([TriPlaneEncoding((16,), 4), TriPlaneEncoding((32,), 4)])
    ensemble = stack_renderers([_renderer(1), _renderer(2)])
    o, d = _rays(7, 0)  # 7 rays cannot be split between two members
    with pytest.raises(ValueError, match="member-major"):
        ensemble(o, d, train=False)
    with pytest.raises(IndexError, match="has 2"):
        ensemble.member(2)
