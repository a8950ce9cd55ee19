"""LiDAR registration losses around the truth through a frozen reference NeRF."""
import sys, json, math, torch, numpy as np
from soac.log import read_log
from soac.calib.config import make_config
from soac.calib.soac_method import SoacCalibrator
from soac.calib.dataset import sample_lidar, lidar_rays
from soac.nerf import losses
from soac.nerf.renderer import surface_width
from soac.geometry.se3 import rotvec_to_rotmat
torch.set_num_threads(1)
state = torch.load(sys.argv[2])
log = read_log(sys.argv[1], time_bound_s=0.0)
cfg = make_config("cpu", state["cfg"])
cal = SoacCalibrator(log, cfg)
for k, r in cal.renderers.items(): r.load_state_dict(state["renderers"][k])
for k, g in cal.grids.items(): g.load(state["grids"][k])
for r in cal.renderers.values(): r.requires_grad_(False)
lid = "velodyne"; ref = cal.reference
gen = torch.Generator().manual_seed(1)
batches = [sample_lidar(cal.lidars[lid], 4096, gen) for _ in range(4)]
T0 = cal.calib.extrinsic(lid).detach().clone()
def loss_at(dt=None, drot=None, kind="surface", seen_only=True):
    t = T0[:3, 3] + (torch.tensor(dt) if dt is not None else 0)
    R = T0[:3, :3] if drot is None else rotvec_to_rotmat(torch.tensor(drot, dtype=T0.dtype)) @ T0[:3, :3]
    cal.calib.set_translation(lid, t); cal.calib.set_rotation(lid, R)
    tot = 0.0
    with torch.no_grad():
        for b in batches:
            poses = cal.calib.poses(lid, cal.lidars[lid].t_rel)
            o, d, rng, end = lidar_rays(poses, b)
            grid = cal.grids[ref]
            keep = grid.query(cal.box.contract(end))
            out = cal.renderers[ref](o[keep], d[keep], train=False, guide_m=rng[keep], seen=grid.query if seen_only else None)
            if kind == "surface":
                tot += float(losses.surface_miss(out.weights, out.distances, rng[keep], surface_width(rng[keep])))
            else:
                tot += float(losses.depth_l1(out.depth, rng[keep]))
    return tot / len(batches)
steps_t = [-0.4, -0.2, -0.1, -0.05, 0.0, 0.05, 0.1, 0.2, 0.4]
steps_r = [math.radians(a) for a in (-4, -2, -1, -0.5, 0, 0.5, 1, 2, 4)]
for kind in ["surface", "depth"]:
    print(kind)
    for ax in range(3):
        v = [loss_at(dt=[s if i == ax else 0 for i in range(3)], kind=kind) for s in steps_t]
        print(" t", "xyz"[ax], " ".join(f"{x:.4f}" for x in v), " argmin", steps_t[int(np.argmin(v))])
    for ax in range(3):
        v = [loss_at(drot=[s if i == ax else 0 for i in range(3)], kind=kind) for s in steps_r]
        print(" r", "xyz"[ax], " ".join(f"{x:.4f}" for x in v), " argmin", round(math.degrees(steps_r[int(np.argmin(v))]),2))
