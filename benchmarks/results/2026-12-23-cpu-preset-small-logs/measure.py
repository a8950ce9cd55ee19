"""The cpu preset as users run it on a small synthetic log, one torch thread (as a test in the
suite runs); prints each sensor's error before and after, its verdict and the run time.

Usage: measure.py CAMERAS FRAMES WIDTH HEIGHT STREET_SEED [THREADS]
"""
import json, sys, time, tempfile
from pathlib import Path
sys.path.insert(0, str(Path(__file__).resolve().parents[3]))
import torch
torch.set_num_threads(int(sys.argv[6]) if len(sys.argv) > 6 else 1)
from tests.helpers import perturbed_synthetic_log
from soac.synth import SynthConfig
from soac.calib.config import make_config
from soac.pipeline import calibrate
from soac.calibration import calibration_from
from soac.evaluate import calibration_errors
cams, frames, w, h, seed = (int(x) for x in sys.argv[1:6])
root = Path(tempfile.mkdtemp(prefix="cpu-"))
log = perturbed_synthetic_log(root, SynthConfig(cameras=cams, lidar=True, frames=frames, width=w, height=h, seed=seed))
t0 = time.time()
res = calibrate(log, make_config("cpu", {"device": "cpu"}))
_, gt = calibration_from("ground-truth", log); _, prior = calibration_from("prior", log)
before = calibration_errors(prior, gt, log.reference)
after = calibration_errors({k: r.pose() for k, r in res.sensors.items()}, gt, log.reference)
for sid, b in before.items():
    a = after[sid]; q = res.sensors[sid].quality
    print(sid, f"before {b.rotation_deg:.3f} {b.translation_cm:.2f} {b.time_ms:.2f}", f"after {a.rotation_deg:.3f} {a.translation_cm:.2f} {a.time_ms:.2f}", q.get("verdict"), q.get("uncertainty"), q.get("reasons", [])[:3])
print("elapsed", round(time.time() - t0), "s", flush=True)
