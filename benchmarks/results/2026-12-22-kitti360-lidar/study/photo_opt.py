"""Register the LiDAR by photometric consistency from perturbed priors (prototype)."""
import sys, math, time, torch, numpy as np, torch.nn.functional as F
from soac.log import read_log
from soac.calib.dataset import load_camera, load_lidar
from soac.geometry.trajectory import Trajectory
from soac.geometry.se3 import pose_to_matrix, rotvec_to_rotmat, invert, rotation_angle_deg
torch.set_num_threads(1)
log = read_log(sys.argv[1], time_bound_s=0.0)
levels = [int(x) for x in sys.argv[2].split(",")]
steps = int(sys.argv[3]); J = int(sys.argv[4]); lr = float(sys.argv[5]); B = int(sys.argv[6]); scale_c = float(sys.argv[7])
s = log.trajectory_samples
traj = Trajectory(s.t_us, s.translations, s.quats_wxyz, dtype=torch.float64)
lid = load_lidar(log, "velodyne", torch.device("cpu"))
Tl = traj(lid.t_rel.double())
gt = pose_to_matrix(log.ground_truth()["velodyne"]).double()
prior = pose_to_matrix(log.priors()["velodyne"]).double()
rng = lid.points.norm(dim=-1); sel = (rng > 2) & (rng < 40)
P_all, F_all = lid.points[sel].double(), lid.frame[sel]
w = torch.zeros(3, dtype=torch.float64, requires_grad=True)
dt = torch.zeros(3, dtype=torch.float64, requires_grad=True)
opt = torch.optim.Adam([{"params": [w], "lr": lr, "base": lr}, {"params": [dt], "lr": lr * 3, "base": lr * 3}])
g = torch.Generator().manual_seed(0)
def err(T):
    return float(rotation_angle_deg(T[:3, :3], gt[:3, :3])), float((T[:3, 3] - gt[:3, 3]).norm() * 100)
t0 = time.time()
for ds in levels:
    cam = load_camera(log, "image_00", ds, torch.device("cpu"))
    Tc_inv = invert(traj(cam.t_rel.double()))
    imgs = cam.images.permute(0, 3, 1, 2).double()
    n, C, H, W = imgs.shape
    tall = imgs.permute(1, 0, 2, 3).reshape(1, C, n * H, W)
    pin = cam.pinhole
    for it in range(steps):
        idx = torch.randint(P_all.shape[0], (B,), generator=g)
        for gr in opt.param_groups: gr['lr'] = gr['base'] * (0.1 ** (it / steps))
        P, Fi = P_all[idx], F_all[idx]
        T = torch.eye(4, dtype=torch.float64)
        R = rotvec_to_rotmat(w) @ prior[:3, :3]
        t = prior[:3, 3] + dt
        A = Tl[Fi]
        pw = (A[:, :3, :3] @ (R @ P.T).T[..., None]).squeeze(-1) + (A[:, :3, :3] @ t[:, None]).squeeze(-1) + A[:, :3, 3]
        offs = torch.arange(-J, J + 1)
        j = (Fi[:, None] + offs[None]).clamp(0, n - 1)  # (B, K)
        okj = ((Fi[:, None] + offs[None]) >= 0) & ((Fi[:, None] + offs[None]) < n)
        Ti = Tc_inv[j]  # B,K,4,4
        pc = (Ti[..., :3, :3] @ pw[:, None, :, None]).squeeze(-1) + Ti[..., :3, 3]
        z = pc[..., 2]
        u = pin.fx * pc[..., 0] / z.clamp_min(1e-3) + pin.cx
        v = pin.fy * pc[..., 1] / z.clamp_min(1e-3) + pin.cy
        ok = okj & (z > 1.0) & (u > 0) & (u < W - 1) & (v > 0) & (v < H - 1)
        vt = v + j * H
        grid = torch.stack([u / (W - 1) * 2 - 1, vt / (n * H - 1) * 2 - 1], -1)
        c = F.grid_sample(tall, grid.view(1, -1, 1, 2), align_corners=True)[0, :, :, 0].T.view(*u.shape, C)
        M = ok.double()[..., None]
        cnt = M.sum(1)
        good = (cnt[:, 0] >= 3).double()
        mean = (c * M).sum(1) / cnt.clamp_min(1)
        res = ((c - mean[:, None]) ** 2 * M).sum(-1)  # B,K
        rob = torch.log1p(res / scale_c)
        loss = ((rob.sum(1) / cnt[:, 0].clamp_min(1)) * good).sum() / good.sum().clamp_min(1)
        opt.zero_grad(); loss.backward(); opt.step()
    with torch.no_grad():
        T = torch.eye(4, dtype=torch.float64); T[:3, :3] = rotvec_to_rotmat(w) @ prior[:3, :3]; T[:3, 3] = prior[:3, 3] + dt
        e = err(T); print(f"ds {ds}: {e[0]:.3f} deg {e[1]:.2f} cm, per-axis cm {((T[:3,3]-gt[:3,3])*100).numpy().round(1)} loss {float(loss):.4f} {time.time()-t0:.0f}s", flush=True)
