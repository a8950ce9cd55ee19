"""Encodings, sampler, renderer and losses: shapes, gradients and the maths they promise."""

from __future__ import annotations

import pytest
import torch

from soac.nerf import losses
from soac.nerf.encoding import (
    HashGridEncoding,
    TriPlaneEncoding,
    _cpu_chunks,
    coarse_to_fine_weights,
)
from soac.nerf.field import DensityField, RadianceField
from soac.nerf.renderer import VolumeRenderer
from soac.nerf.sampler import Spacing, interlevel_loss, sample_pdf, uniform_bins
from soac.nerf.scenebox import SceneBox


@pytest.mark.parametrize(
    "enc",
    [
        TriPlaneEncoding((16, 32), 4, (2.0, 1.0, 0.5)),
        HashGridEncoding(levels=4, log2_table=12, features=2),
    ],
)
def test_encodings_pass_gradients_to_coordinates(enc) -> None:
    x = (torch.rand(50, 3) * 1.8 - 0.9).requires_grad_(True)
    f = enc(x)
    assert f.shape == (50, enc.out_dim)
    f.square().sum().backward()
    assert x.grad is not None and x.grad.abs().sum() > 0


def test_coarse_to_fine_weights_bring_the_levels_in_one_by_one() -> None:
    assert coarse_to_fine_weights(4, 0.0).tolist() == [1.0, 0.0, 0.0, 0.0]
    assert coarse_to_fine_weights(4, 1.0).tolist() == [1.0, 0.0, 0.0, 0.0]
    half = coarse_to_fine_weights(4, 2.5)
    assert half[:2].tolist() == [1.0, 1.0] and half[3] == 0.0
    assert half[2] == pytest.approx(0.5)
    assert coarse_to_fine_weights(4, 4.0).tolist() == [1.0] * 4
    assert coarse_to_fine_weights(4, float("inf")).tolist() == [1.0] * 4
    # Monotone in alpha, level by level.
    steps = torch.stack([coarse_to_fine_weights(5, a / 4) for a in range(0, 21)])
    assert (steps[1:] >= steps[:-1]).all()


@pytest.mark.parametrize(
    "enc",
    [
        TriPlaneEncoding((16, 32, 64), 4, (2.0, 1.0, 0.5)),
        HashGridEncoding(levels=3, log2_table=12, features=2),
    ],
)
def test_levels_that_are_off_change_nothing_and_learn_nothing(enc) -> None:
    x = torch.rand(64, 3) * 1.8 - 0.9
    enc.set_coarse_to_fine(1.0)
    coarse = enc(x)
    f = enc.features
    assert coarse[:, f:].abs().max() == 0
    # Scrambling the fine levels' parameters leaves a coarse-only encoding as it was.
    with torch.no_grad():
        for p in enc.parameters():
            p.add_(torch.randn_like(p))
    moved = enc(x)
    assert not torch.equal(moved[:, :f], coarse[:, :f])
    enc.zero_grad()
    moved.square().sum().backward()
    grads = [p.grad for p in enc.parameters()]
    if isinstance(enc, TriPlaneEncoding):
        assert all(g.abs().sum() > 0 for g in grads[:3])
        assert all(g is None or g.abs().sum() == 0 for g in grads[3:])
    else:
        assert grads[0][0].abs().sum() > 0 and grads[0][1:].abs().sum() == 0
    enc.set_coarse_to_fine(float("inf"))
    assert enc(x)[:, f:].abs().max() > 0


def test_triplane_split_across_threads_matches_one_lookup() -> None:
    """On a CPU the lookups are split into one batch entry per thread; the features and
    every gradient must be those of a single entry, also for a count that does not split
    evenly."""
    torch.manual_seed(0)
    enc = TriPlaneEncoding((16, 32, 64), 4, (2.0, 1.0, 0.5))
    x = torch.rand(3001, 3) * 1.8 - 0.9
    results = []
    threads = torch.get_num_threads()
    try:
        for n in (1, 2):
            torch.set_num_threads(n)
            assert _cpu_chunks(x) == n
            enc.zero_grad()
            xs = x.clone().requires_grad_(True)
            f = enc(xs)
            (f * torch.linspace(-1, 1, f.numel()).view_as(f)).sum().backward()
            results.append((f.detach(), xs.grad, [p.grad.clone() for p in enc.parameters()]))
    finally:
        torch.set_num_threads(threads)
    (f1, gx1, gp1), (f2, gx2, gp2) = results
    assert f1.shape == f2.shape == (3001, enc.out_dim)
    torch.testing.assert_close(f2, f1)
    torch.testing.assert_close(gx2, gx1)
    for a, b in zip(gp1, gp2, strict=True):
        torch.testing.assert_close(b, a, rtol=1e-4, atol=1e-6)


def test_encoding_checks_shape() -> None:
    with pytest.raises(ValueError, match=r"\(N, 3\)"):
        TriPlaneEncoding((8,), 2)(torch.zeros(4, 2))


def test_contraction_is_identity_inside_and_bounded_outside() -> None:
    box = SceneBox((10.0, 0.0, 0.0), (20.0, 10.0, 5.0))
    inside = torch.tensor([[15.0, 2.0, 1.0]])
    assert torch.allclose(box.contract(inside) * 2, box.normalize(inside))
    far = torch.tensor([[1e6, -1e6, 3e5]])
    assert box.contract(far).abs().max() <= 1.0


def test_spacing_round_trip() -> None:
    sp = Spacing(1.0, 1000.0, 10.0)
    s = torch.linspace(0, 1, 101)
    t = sp.to_t(s)
    assert float(t[0]) == pytest.approx(1.0) and float(t[-1]) == pytest.approx(1000.0, rel=1e-4)
    assert torch.allclose(sp.to_s(t), s, atol=1e-5)
    assert bool((t[1:] > t[:-1]).all())


def test_sample_pdf_follows_the_weights() -> None:
    bins = uniform_bins(2, 20, False, torch.device("cpu"))
    w = torch.zeros(2, 20)
    w[:, 7] = 1.0
    s = sample_pdf(bins, w, 32, train=False, uniform_mix=0.0)
    inner = s[:, 1:-1]
    assert bool(((inner >= 0.35 - 1e-6) & (inner <= 0.40 + 1e-6)).float().mean() > 0.9)
    flat = sample_pdf(bins, w, 32, train=False, anneal=0.0, uniform_mix=0.0)
    assert float((flat[:, 1:] - flat[:, :-1]).std()) < 0.01


def test_interlevel_loss_is_zero_when_the_proposal_bounds_the_fine_weights() -> None:
    s = torch.linspace(0, 1, 11).expand(1, 11)
    w = torch.zeros(1, 10)
    w[0, 3] = 0.9
    assert float(interlevel_loss(s, w, s, w)) == pytest.approx(0.0, abs=1e-9)
    assert float(interlevel_loss(s, w, s, torch.zeros(1, 10))) > 0.5


def _renderer() -> VolumeRenderer:
    box = SceneBox((0.0, 0.0, 0.0), (20.0, 20.0, 10.0))
    field = RadianceField(TriPlaneEncoding((16, 32), 4), hidden=16)
    props = [DensityField(TriPlaneEncoding((8,), 2))]
    return VolumeRenderer(field, props, box, Spacing(1.0, 500.0, 10.0), (16,), 8)


def test_renderer_outputs_and_pose_gradient() -> None:
    r = _renderer()
    o = torch.zeros(5, 3, requires_grad=True)
    d = torch.nn.functional.normalize(torch.randn(5, 3), dim=-1)
    out = r(o, d, train=True, guide_m=torch.full((5,), 7.0))
    assert out.rgb.shape == (5, 3) and out.depth.shape == (5,)
    assert bool((out.acc <= 1 + 1e-5).all())
    (out.rgb.sum() + out.depth.sum()).backward()
    assert o.grad is not None and o.grad.abs().sum() > 0
    with pytest.raises(ValueError, match="must both be"):
        r(torch.zeros(5, 3), torch.zeros(4, 3))


def test_guided_samples_bracket_the_range() -> None:
    r = _renderer()
    o = torch.zeros(3, 3)
    d = torch.tensor([[1.0, 0, 0]] * 3)
    out = r(o, d, train=False, guide_m=torch.tensor([5.0, 12.0, 40.0]))
    x_world = out.points * 2 * torch.tensor(r.box.half_extent)
    for k, rng in enumerate((5.0, 12.0, 40.0)):
        assert bool(((x_world[k, :, 0] - rng).abs() < 2.5).any())


def test_photometric_counts_only_valid_rays() -> None:
    pred = torch.zeros(4, 3)
    target = torch.ones(4, 3)
    valid = torch.tensor([True, False, False, False])
    assert float(losses.photometric(pred, target, valid)) == pytest.approx(1.0)
    target[1:] = 0
    assert float(losses.photometric(pred, target, valid)) == pytest.approx(1.0)
    assert float(losses.photometric(pred, target)) == pytest.approx(0.25)


def test_dssim() -> None:
    x = torch.rand(3, 6, 6, 3)
    assert float(losses.dssim(x, x)) == pytest.approx(0.0, abs=1e-6)
    y = torch.rand(3, 6, 6, 3)
    assert float(losses.dssim(x, y)) > 0.1
    valid = torch.ones(3, 6, 6, dtype=torch.bool)
    valid[1, 0, 0] = False
    y2 = x.clone()
    y2[1] = torch.rand(6, 6, 3)
    assert float(losses.dssim(x, y2, valid)) == pytest.approx(0.0, abs=1e-6)
    with pytest.raises(ValueError, match="dssim"):
        losses.dssim(x[0], x[0])


def test_depth_losses() -> None:
    assert float(losses.depth_l1(torch.tensor([1.0, 3.0]), torch.tensor([2.0, 2.0]))) == 1.0
    assert float(losses.depth_l1(torch.tensor([1.0]), torch.tensor([3.0]), 2.0)) == 1.0
    assert float(losses.depth_smoothness(torch.full((2, 4, 4), 5.0))) == 0.0
    ramp = torch.arange(4.0).expand(1, 4, 4)
    assert float(losses.depth_smoothness(ramp)) == pytest.approx(1.0)


def test_density_activation_reaches_surface_densities_and_stays_finite() -> None:
    from soac.nerf.field import density_activation

    h = torch.tensor([-10.0, 0.0, 6.0, 1e4], requires_grad=True)
    sigma = density_activation(h)
    values = sigma.detach()
    assert bool(torch.isfinite(values).all()) and float(values[0]) < 1e-4
    # A raw output of a few units is already an opaque surface over a few centimetres.
    assert float(values[2]) > 100.0
    sigma.sum().backward()
    assert h.grad is not None and bool(torch.isfinite(h.grad).all())


def test_line_of_sight_prefers_a_surface_at_the_range_to_a_fog_with_the_same_mean() -> None:
    t = torch.linspace(1.0, 19.0, 19)[None]  # sample midpoints, metres
    target = torch.tensor([10.0])
    margin = torch.tensor([0.5])
    surface = (t == 10.0).float()
    fog = torch.full_like(t, 1.0 / 19)  # expected depth 10 m as well
    early = (t == 6.0).float()
    s = losses.line_of_sight(surface, t, target, margin)
    assert float(s) == pytest.approx(0.0)
    assert float((fog * t).sum()) == pytest.approx(10.0)
    assert float(losses.line_of_sight(fog, t, target, margin)) > 0.5
    assert float(losses.line_of_sight(early, t, target, margin)) > 1.5


def test_surface_miss_is_lowest_with_the_weight_at_the_range() -> None:
    t = torch.linspace(1.0, 19.0, 19)[None]
    target = torch.tensor([10.0])
    width = torch.tensor([0.5])
    at = (t == 10.0).float()
    near = (t == 11.0).float()
    far = (t == 16.0).float()
    half = 0.5 * at  # a half-transparent surface at the range, the rest nowhere
    assert float(losses.surface_miss(at, t, target, width)) == pytest.approx(0.0)
    assert float(losses.surface_miss(near, t, target, width)) > 0.8
    assert float(losses.surface_miss(far, t, target, width)) == pytest.approx(1.0)
    assert float(losses.surface_miss(half, t, target, width)) == pytest.approx(0.5)
    # Its gradient pulls weight onto the range.
    w = torch.full_like(t, 0.05, requires_grad=True)
    losses.surface_miss(w, t, target, width).backward()
    assert w.grad is not None and int(w.grad.argmin()) == 9


def test_seen_space_limits_where_the_renderer_finds_density() -> None:
    r = _renderer()
    o = torch.zeros(4, 3)
    d = torch.tensor([[1.0, 0, 0]] * 4)
    with torch.no_grad():
        free = r(o, d, train=False)
        nothing = r(o, d, train=False, seen=lambda x: torch.zeros(x.shape[0], dtype=torch.bool))
        everything = r(o, d, train=False, seen=lambda x: torch.ones(x.shape[0], dtype=torch.bool))
    assert float(free.acc.min()) > 0
    assert float(nothing.acc.abs().max()) == 0.0
    assert torch.allclose(everything.acc, free.acc) and torch.allclose(everything.rgb, free.rgb)


def test_distortion_matches_its_definition_and_prefers_one_surface_to_a_fog() -> None:
    edges = torch.tensor([[0.0, 0.1, 0.3, 0.6, 1.0]])
    w = torch.tensor([[0.1, 0.4, 0.3, 0.2]])
    mid = (edges[0, 1:] + edges[0, :-1]) / 2
    width = edges[0, 1:] - edges[0, :-1]
    by_hand = (
        sum(float(w[0, i] * w[0, j] * (mid[i] - mid[j]).abs()) for i in range(4) for j in range(4))
        + float((w[0] ** 2 * width).sum()) / 3
    )
    assert float(losses.distortion(edges, w)) == pytest.approx(by_hand, rel=1e-6)
    # The same total weight: all in one interval against spread over the ray.
    surface = torch.tensor([[0.0, 0.0, 0.9, 0.0]])
    fog = torch.full((1, 4), 0.225)
    assert float(losses.distortion(edges, surface)) < float(losses.distortion(edges, fog))
    # Its gradient moves weight from the far intervals towards where most of it is.
    w = w.clone().requires_grad_(True)
    losses.distortion(edges, w).backward()
    assert w.grad is not None and float(w.grad[0, 3]) > float(w.grad[0, 1])
    with pytest.raises(ValueError, match="edges"):
        losses.distortion(edges[:, :-1], w)


def test_renderer_gives_the_edges_of_its_fine_samples() -> None:
    r = _renderer()
    d = torch.nn.functional.normalize(torch.randn(5, 3), dim=-1)
    out = r(torch.zeros(5, 3), d, guide_m=torch.full((5,), 4.0), guide_samples=4)
    assert out.edges.shape == (5, out.weights.shape[1] + 1)
    assert bool((out.edges[:, 1:] >= out.edges[:, :-1]).all())
    assert float(out.edges.min()) >= 0.0 and float(out.edges.max()) <= 1.0
    assert float(losses.distortion(out.edges, out.weights).detach()) >= 0.0
