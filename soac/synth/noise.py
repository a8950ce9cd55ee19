"""Procedural value noise: the multi-scale texture detail of the synthetic street.

Hash-based lattice noise keeps textures a pure function of surface coordinates, so every
camera sees the same detail on the same surface point (what photometric registration needs).
"""

from __future__ import annotations

import torch

_MASK = (1 << 24) - 1


def hash2(ix: torch.Tensor, iy: torch.Tensor, seed: torch.Tensor | int) -> torch.Tensor:
    """Integer lattice coordinates (int64) to pseudo-random floats in [0, 1)."""
    # int32 arithmetic wraps on overflow, which is all a hash needs, at half the memory
    # traffic of int64.
    s = torch.as_tensor(seed).to(torch.int32)
    h = ix.to(torch.int32) * 73856093 ^ iy.to(torch.int32) * 19349663 ^ s * 83492791
    h = (h ^ (h >> 13)) * 1274126177
    h = h ^ (h >> 16)
    return (h & _MASK).to(torch.float32) * (1.0 / float(_MASK + 1))


def value_noise(u: torch.Tensor, v: torch.Tensor, seed: torch.Tensor | int) -> torch.Tensor:
    """Smooth noise in [0, 1) with unit lattice spacing, ``u``/``v`` any shape."""
    fu = torch.floor(u)
    fv = torch.floor(v)
    iu = fu.to(torch.int32)
    iv = fv.to(torch.int32)
    su = u - fu
    sv = v - fv
    su = su * su * (3 - 2 * su)
    sv = sv * sv * (3 - 2 * sv)
    a = hash2(iu, iv, seed)
    b = hash2(iu + 1, iv, seed)
    c = hash2(iu, iv + 1, seed)
    d = hash2(iu + 1, iv + 1, seed)
    return (a + (b - a) * su) + ((c + (d - c) * su) - (a + (b - a) * su)) * sv


def fbm(
    u: torch.Tensor, v: torch.Tensor, seed: torch.Tensor | int, scales: tuple[float, ...]
) -> torch.Tensor:
    """Sum of octaves at the given lattice spacings (metres), normalised to about [0, 1]."""
    total = torch.zeros_like(u)
    weight = 0.0
    for k, s in enumerate(scales):
        w = 1.0 / (k + 1)
        total = total + w * value_noise(u / s, v / s, torch.as_tensor(seed) * 7 + 31 * k)
        weight += w
    return total / weight
