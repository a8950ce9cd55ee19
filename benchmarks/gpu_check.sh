#!/usr/bin/env bash
# Checks the CUDA path on a CUDA machine in at most 5 minutes: CPU/CUDA parity, field
# throughput, 200 profiled gpu-preset steps, a two-epoch gpu-preset calibration.
#
# Run from the repository root on a machine whose python3 has CUDA PyTorch. Packages that
# image lacks (roma, pydantic and its parts, pydantic-settings, rich, pillow if missing)
# travel as wheels in .whl/ (see the device tool's README); results go to $OUT.
set -euo pipefail
cd "$(dirname "$0")/.."
OUT=${OUT:-/tmp/gpu-check}
mkdir -p "$OUT"
if compgen -G ".whl/*.whl" > /dev/null; then
  python3 -m pip install -q --no-index --no-deps --no-compile --target /tmp/site .whl/*.whl
  export PYTHONPATH=/tmp/site:$PWD
else
  export PYTHONPATH=$PWD
fi
export PYTHONUNBUFFERED=1
nvidia-smi --query-gpu=name,memory.total,driver_version --format=csv | tee "$OUT/gpu.txt"

python3 - <<'PY' | tee "$OUT/parity.txt"
import torch
from soac.nerf.encoding import TriPlaneEncoding
from soac.nerf.field import DensityField, RadianceField
from soac.nerf.renderer import VolumeRenderer
from soac.nerf.sampler import Spacing
from soac.nerf.scenebox import SceneBox
assert torch.cuda.is_available(), "CUDA is not available to torch"
torch.manual_seed(0)
box = SceneBox((0.0, 0.0, 0.0), (40.0, 30.0, 12.0))
def make():
    torch.manual_seed(0)
    f = RadianceField(TriPlaneEncoding((32, 64), 4, box.half_extent), hidden=16)
    p = [DensityField(TriPlaneEncoding((16, 32), 4, box.half_extent))]
    return VolumeRenderer(f, p, box, Spacing(1.0, 1000.0, 10.0), (32,), 16)
o = torch.zeros(256, 3); d = torch.nn.functional.normalize(torch.randn(256, 3), dim=-1)
out = {}
for dev in ("cpu", "cuda"):
    r = make().to(dev)
    oo = o.to(dev).requires_grad_(True)
    res = r(oo, d.to(dev), train=False)
    res.rgb.sum().backward()
    out[dev] = (res.rgb.detach().cpu(), oo.grad.cpu())
print("max |rgb cpu - cuda|", float((out["cpu"][0] - out["cuda"][0]).abs().max()))
print("max |d rgb/d origin cpu - cuda|", float((out["cpu"][1] - out["cuda"][1]).abs().max()))
PY

python3 -m soac.cli.main bench --throughput-only --device cuda --out "$OUT/bench" | tee "$OUT/throughput.txt"
python3 -m soac.cli.main synth "$OUT/log" --frames 40 --size 320x192 --seed 0
python3 -m soac.cli.main perturb "$OUT/log" --seed 0 --out "$OUT/log-perturbed"
# 200 steps of the gpu preset with every term on, timed, then 20 profiled: the host syncs
# per step and the time the host waits in them (benchmarks/step_profile.py).
python3 -m benchmarks.step_profile "$OUT/log-perturbed" --preset gpu --device cuda \
  --steps 200 --json "$OUT/step_profile.json" | tee "$OUT/step_profile.txt"
# Two epochs of the gpu preset end to end (polish and assessment included): the path a job
# takes, in minutes rather than the full run's.
echo '{"preset": "gpu", "epochs": 2}' > "$OUT/two-epochs.json"
/usr/bin/time -v python3 -m soac.cli.main calibrate "$OUT/log-perturbed" \
  --config "$OUT/two-epochs.json" --device cuda --out "$OUT/result.json" \
  2> "$OUT/time.txt" | tee "$OUT/calibrate.txt"
grep -E "Elapsed|Maximum resident" "$OUT/time.txt" || true
python3 -m soac.cli.main evaluate "$OUT/result.json" "$OUT/log-perturbed" --json \
  | tee "$OUT/errors.json"
