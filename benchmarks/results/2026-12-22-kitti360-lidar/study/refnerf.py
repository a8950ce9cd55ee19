"""Train the reference NeRF of a log at its truth (LiDAR unused) and save the calibrator."""
import sys, time, torch
from soac.log import read_log
from soac.calib.config import make_config
from soac.calib.soac_method import SoacCalibrator
torch.set_num_threads(int(sys.argv[3]) if len(sys.argv) > 3 else 1)
log = read_log(sys.argv[1], time_bound_s=0.0)
over = dict(quality=False, polish_steps=0, polish_lidar_height_m=0.0, polish_reference_draws=1,
            hop_fraction=None, device="cpu", delay_epochs={"velodyne": 18})
import json
over.update(json.loads(sys.argv[4]) if len(sys.argv) > 4 else {})
cfg = make_config("cpu", over)
cal = SoacCalibrator(log, cfg)
t = time.time(); cal.run(); print("trained", time.time() - t, "s", cal.losses if hasattr(cal,'losses') else '')
torch.save({"renderers": {k: r.state_dict() for k, r in cal.renderers.items()},
            "grids": {k: g.state() for k, g in cal.grids.items()}, "cfg": over}, sys.argv[2])
