"""Field training throughput: rays per second for forward, backward and optimizer step.

The tri-plane and the hash grid run behind the same sampler, MLPs and batch, side by side
in one process, so only the encoding differs.
"""

from __future__ import annotations

import time
from dataclasses import asdict, dataclass

import torch

from soac.calib.config import make_config
from soac.nerf.encoding import HashGridEncoding, TriPlaneEncoding
from soac.nerf.field import DensityField, RadianceField
from soac.nerf.renderer import VolumeRenderer
from soac.nerf.sampler import Spacing
from soac.nerf.scenebox import SceneBox


@dataclass(frozen=True)
class Throughput:
    encoding: str
    rays_per_s: float
    ms_per_step: float
    rays_per_step: int
    steps: int
    device: str
    parameters: int


def _renderer(encoding: torch.nn.Module, device: torch.device) -> VolumeRenderer:
    box = SceneBox((0.0, 0.0, 0.0), (40.0, 30.0, 12.0))
    field = RadianceField(encoding, hidden=32)
    proposals = [
        DensityField(TriPlaneEncoding((32, 64), 4, (40.0, 30.0, 12.0))),
        DensityField(TriPlaneEncoding((64, 128), 4, (40.0, 30.0, 12.0))),
    ]
    return VolumeRenderer(field, proposals, box, Spacing(1.0, 1000.0, 10.0), (48, 24), 16).to(
        device
    )


def measure(
    name: str,
    encoding: torch.nn.Module,
    device: torch.device,
    rays: int = 1024,
    steps: int = 30,
    warmup: int = 5,
) -> Throughput:
    torch.manual_seed(0)
    r = _renderer(encoding, device)
    opt = torch.optim.Adam(r.parameters(), lr=1e-2, eps=1e-15)
    o = torch.zeros(rays, 3, device=device)
    target = torch.rand(rays, 3, device=device)

    def step() -> None:
        d = torch.nn.functional.normalize(torch.randn(rays, 3, device=device), dim=-1)
        out = r(o, d, train=True)
        loss = ((out.rgb - target) ** 2).mean() + out.interlevel
        opt.zero_grad(set_to_none=True)
        loss.backward()
        opt.step()

    for _ in range(warmup):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    start = time.perf_counter()
    for _ in range(steps):
        step()
    if device.type == "cuda":
        torch.cuda.synchronize()
    dt = time.perf_counter() - start
    return Throughput(
        name,
        rays * steps / dt,
        dt / steps * 1e3,
        rays,
        steps,
        str(device),
        sum(p.numel() for p in r.field.parameters()),
    )


def compare(device: torch.device, rays: int = 1024, steps: int = 30) -> list[Throughput]:
    aspect = (40.0, 30.0, 12.0)
    # The tri-plane the cpu preset trains, so the figure is the one calibration runs get.
    cpu = make_config("cpu")
    levels = ",".join(map(str, cpu.resolutions))
    return [
        measure(
            f"tri-plane ({levels}) x {cpu.features}",
            TriPlaneEncoding(cpu.resolutions, cpu.features, aspect),
            device,
            rays,
            steps,
        ),
        measure(
            "hash grid 16 levels x 2, 2^19",
            HashGridEncoding(16, 19, 2, 16, 2048),
            device,
            rays,
            steps,
        ),
    ]


def as_json(results: list[Throughput]) -> list[dict[str, object]]:
    return [asdict(r) for r in results]
