import sys, json, torch, math
from soac.log import read_log
from soac.calib.config import make_config
from soac.calib.soac_method import SoacCalibrator
from soac.calib import lidar_photometric as lp
from soac.geometry.se3 import pose_to_matrix, rotation_angle_deg
torch.set_num_threads(2)
log = read_log(sys.argv[1], time_bound_s=0.0)
over = json.load(open(sys.argv[2])); over.pop("preset"); over.update(json.loads(sys.argv[3]) if len(sys.argv) > 3 else {})
cal = SoacCalibrator(log, make_config("cpu", over))
gt = pose_to_matrix(log.ground_truth()["velodyne"])
def err():
    T = cal.calib.extrinsic("velodyne").detach().double()
    return round(float(rotation_angle_deg(T[:3,:3], gt[:3,:3])),3), round(float((T[:3,3]-gt[:3,3]).norm()*100),2)
print("prior", err())
orig = torch.optim.LBFGS.step
def step(self, closure):
    out = orig(self, closure); print(" level done", err(), float(closure()), flush=True); return out
torch.optim.LBFGS.step = step
r = lp.register_photometric(cal, "velodyne"); print(r)
print("final", err())
