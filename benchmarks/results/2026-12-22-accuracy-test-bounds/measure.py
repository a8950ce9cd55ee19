"""Measure the accuracy tests' configs: absolute errors before/after, one torch thread."""
import json, sys, time, tempfile
from pathlib import Path
sys.path.insert(0, "/work/main")
import torch
torch.set_num_threads(1)
import pytest
from tests.calib import test_accuracy as T
from tests.calib.conftest import tiny_config
from tests.helpers import perturbed_synthetic_log
from soac.synth import SynthConfig
from soac.calib.config import make_config

which = sys.argv[1]
root = Path(tempfile.mkdtemp(prefix=f"acc-{which}-"))
t0 = time.time()
def show(before, after, extra=""):
    out = {sid: {"before": [round(b.rotation_deg, 3), round(b.translation_cm, 2), round(b.time_ms, 2)],
                 "after": [round(after[sid].rotation_deg, 3), round(after[sid].translation_cm, 2), round(after[sid].time_ms, 2)]}
           for sid, b in before.items()}
    print(which, json.dumps(out), extra, f"{time.time()-t0:.0f}s", flush=True)

if which == "rotation":
    log = perturbed_synthetic_log(root, SynthConfig(cameras=3, lidar=False, frames=12, width=96, height=64, seed=1))
    cfg = tiny_config(**T.CAMERA_RUN, epochs=6, resolutions=(32, 64, 128), lr_calib_start=4e-3, lr_calib_end=1e-3, warmup_epochs=1)
    show(*T.errors_before_and_after(log, cfg))
elif which == "translation":
    log = perturbed_synthetic_log(root, SynthConfig(cameras=3, lidar=False, frames=20, width=128, height=80, seed=1), (1.0, 0.3, 0.0))
    cfg = tiny_config(**T.CAMERA_RUN, epochs=10, resolutions=(32, 64, 128, 256), box_margin_m=(15.0, 15.0, 8.0), lr_calib_start=8e-3, lr_calib_end=8e-4, lr_translation_scale=3.0, learn_time=False, warmup_epochs=2)
    show(*T.errors_before_and_after(log, cfg))
elif which in ("lidar", "moisst"):
    log = perturbed_synthetic_log(root, SynthConfig(cameras=1, lidar=True, frames=20, width=64, height=40, supersample=1, seed=1), (2.0, 0.3, 30.0))
    cfg = tiny_config(epochs=6, steps_per_epoch=40, lidar_rays=256, lidar_teaches=False, lidar_registration_loss="surface", lidar_seen_only=True, w_lidar_scan=10.0, lidar_scan_gap_frames=10, lr_calib_start=8e-3, lr_calib_end=4e-3, lr_translation_scale=3.0, quality=(which == "lidar"), **({"method": "moisst"} if which == "moisst" else {}))
    before, after = T.errors_before_and_after(log, cfg)
    from soac.calibration import calibration_from
    from soac.pipeline import calibrate
    show(before, after)
elif which == "cpu":
    log = perturbed_synthetic_log(root, SynthConfig(cameras=3, lidar=True, frames=int(sys.argv[2]), width=int(sys.argv[3]), height=int(sys.argv[4]), seed=1))
    cfg = make_config("cpu", {"device": "cpu"})
    from soac.pipeline import calibrate
    res = calibrate(log, cfg)
    from soac.calibration import calibration_from
    from soac.evaluate import calibration_errors
    _, gt = calibration_from("ground-truth", log); _, prior = calibration_from("prior", log)
    before = calibration_errors(prior, gt, log.reference)
    after = calibration_errors({k: r.pose() for k, r in res.sensors.items()}, gt, log.reference)
    show(before, after, json.dumps({s: r.quality.get("verdict") for s, r in res.sensors.items()}))
if which == "verdict":
    from soac.pipeline import calibrate
    from soac.calibration import calibration_from
    from soac.evaluate import calibration_errors
    err = tuple(float(x) for x in sys.argv[2].split(","))
    log = perturbed_synthetic_log(root, SynthConfig(cameras=1, lidar=True, frames=20, width=64, height=40, supersample=1, seed=1), err)
    cfg = tiny_config(epochs=6, steps_per_epoch=40, lidar_rays=256, lidar_teaches=False, lidar_registration_loss="surface", lidar_seen_only=True, w_lidar_scan=10.0, lidar_scan_gap_frames=10, lr_calib_start=8e-3, lr_calib_end=4e-3, lr_translation_scale=3.0, quality=True)
    res = calibrate(log, cfg)
    _, gt = calibration_from("ground-truth", log)
    after = calibration_errors({k: r.pose() for k, r in res.sensors.items()}, gt, log.reference)
    q = res.sensors["lidar_top"].quality
    print(which, err, after["lidar_top"], q["verdict"], q["reasons"][:2], q["uncertainty"], f"{time.time()-t0:.0f}s", flush=True)
if which == "rotation_only":
    log = perturbed_synthetic_log(root, SynthConfig(cameras=3, lidar=False, frames=12, width=96, height=64, seed=1), (5.0, 0.0, 0.0))
    cfg = tiny_config(**T.CAMERA_RUN, epochs=6, resolutions=(32, 64, 128), lr_calib_start=4e-3, lr_calib_end=1e-3, warmup_epochs=1, learn_time=False)
    show(*T.errors_before_and_after(log, cfg))
if which == "lidar_height":
    log = perturbed_synthetic_log(root, SynthConfig(cameras=1, lidar=True, frames=20, width=64, height=40, supersample=1, seed=1), (2.0, 0.3, 30.0))
    cfg = tiny_config(epochs=6, steps_per_epoch=40, lidar_rays=256, lidar_teaches=False, lidar_registration_loss="surface", lidar_seen_only=True, w_lidar_scan=10.0, lidar_scan_gap_frames=10, lr_calib_start=8e-3, lr_calib_end=4e-3, lr_translation_scale=3.0, quality=False, polish_lidar_height_m=0.75)
    from soac.pipeline import calibrate
    from soac.calibration import calibration_from
    res = calibrate(log, cfg)
    _, gt = calibration_from("ground-truth", log); _, prior = calibration_from("prior", log)
    e = res.sensors["lidar_top"].translation; g = gt["lidar_top"].translation; p0 = prior["lidar_top"].translation
    print(which, "after xyz cm", [round((e[i]-g[i])*100, 2) for i in range(3)], "prior xyz cm", [round((p0[i]-g[i])*100, 2) for i in range(3)], f"{time.time()-t0:.0f}s", flush=True)
if which == "lidar_xyz":
    log = perturbed_synthetic_log(root, SynthConfig(cameras=1, lidar=True, frames=20, width=64, height=40, supersample=1, seed=1), (2.0, 0.3, 30.0))
    for method in ("soac", "moisst"):
        cfg = tiny_config(epochs=6, steps_per_epoch=40, lidar_rays=256, lidar_teaches=False, lidar_registration_loss="surface", lidar_seen_only=True, w_lidar_scan=10.0, lidar_scan_gap_frames=10, lr_calib_start=8e-3, lr_calib_end=4e-3, lr_translation_scale=3.0, quality=False, method=method)
        from soac.pipeline import calibrate
        from soac.calibration import calibration_from
        res = calibrate(log, cfg)
        _, gt = calibration_from("ground-truth", log)
        e = res.sensors["lidar_top"].translation; g = gt["lidar_top"].translation
        print(which, method, "after xyz cm", [round((e[i]-g[i])*100, 2) for i in range(3)], f"{time.time()-t0:.0f}s", flush=True)
