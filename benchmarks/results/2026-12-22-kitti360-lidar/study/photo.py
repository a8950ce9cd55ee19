"""LiDAR photometric consistency across the reference camera's frames: landscape at GT."""
import sys, math, torch, numpy as np, torch.nn.functional as F
from soac.log import read_log
from soac.calib.dataset import load_camera, load_lidar
from soac.geometry.trajectory import Trajectory
from soac.geometry.se3 import pose_to_matrix, rotvec_to_rotmat, invert
torch.set_num_threads(1)
log = read_log(sys.argv[1], time_bound_s=0.0)
ds = int(sys.argv[2]) if len(sys.argv) > 2 else 4
cam = load_camera(log, "image_00", ds, torch.device("cpu"))
lid = load_lidar(log, "velodyne", torch.device("cpu"))
s = log.trajectory_samples
traj = Trajectory(s.t_us, s.translations, s.quats_wxyz, dtype=torch.float64)
Tcam = traj(cam.t_rel.double())  # (N,4,4) T_world_cam
Tlid_ref = traj(lid.t_rel.double())
gt = pose_to_matrix(log.ground_truth()["velodyne"]).double()
imgs = cam.images.permute(0, 3, 1, 2).double()  # N,3,H,W
gray = imgs.mean(1, keepdim=True)
def blur(x, sigma):
    if sigma <= 0: return x
    r = int(3 * sigma); k = torch.exp(-torch.arange(-r, r + 1).double() ** 2 / (2 * sigma ** 2)); k = k / k.sum()
    c = x.shape[1]
    x = F.conv2d(F.pad(x, (r, r, 0, 0), mode="replicate"), k.view(1, 1, 1, -1).expand(c, 1, 1, -1).contiguous(), groups=c)
    return F.conv2d(F.pad(x, (0, 0, r, r), mode="replicate"), k.view(1, 1, -1, 1).expand(c, 1, -1, 1).contiguous(), groups=c)
pin = cam.pinhole; H, W = cam.images.shape[1:3]
rng = lid.points.norm(dim=-1); sel = (rng > 2) & (rng < 40)
P, Fi = lid.points[sel].double(), lid.frame[sel]
g = torch.Generator().manual_seed(0)
idx = torch.randint(P.shape[0], (20000,), generator=g)
P, Fi = P[idx], Fi[idx]
J = int(sys.argv[3]) if len(sys.argv) > 3 else 5
def loss(T, img):
    pw = (Tlid_ref[Fi] @ T)[:, :3, :3] @ P[..., None]
    pw = pw.squeeze(-1) + (Tlid_ref[Fi] @ T)[:, :3, 3]
    cols, masks = [], []
    n = Tcam.shape[0]
    for o in range(-J, J + 1):
        j = (Fi + o)
        okj = (j >= 0) & (j < n); jj = j.clamp(0, n - 1)
        Tinv = invert(Tcam[jj])
        pc = (Tinv[:, :3, :3] @ pw[..., None]).squeeze(-1) + Tinv[:, :3, 3]
        z = pc[:, 2]
        u = pin.fx * pc[:, 0] / z.clamp_min(1e-3) + pin.cx; v = pin.fy * pc[:, 1] / z.clamp_min(1e-3) + pin.cy
        ok = okj & (z > 1.0) & (u > 0) & (u < W - 1) & (v > 0) & (v < H - 1)
        grid = torch.stack([u / (W - 1) * 2 - 1, v / (H - 1) * 2 - 1], -1)
        c = F.grid_sample(img[jj].unsqueeze(0).expand(1, -1, -1, -1, -1)[0] if False else img, grid.view(1, -1, 1, 2).expand(img.shape[0], -1, -1, -1), align_corners=True) if False else None
        # gather per-point image: sample image jj for each point
        c = torch.zeros(P.shape[0], img.shape[1], dtype=img.dtype)
        for fr in torch.unique(jj[ok]).tolist():
            m = ok & (jj == fr)
            c[m] = F.grid_sample(img[fr:fr + 1], grid[m].view(1, -1, 1, 2), align_corners=True)[0, :, :, 0].T
        cols.append(c); masks.append(ok)
    C = torch.stack(cols, 1); M = torch.stack(masks, 1).double()[..., None]
    cnt = M.sum(1)
    good = cnt[:, 0] >= 3
    mean = (C * M).sum(1) / cnt.clamp_min(1)
    var = (((C - mean[:, None]) ** 2) * M).sum(1) / cnt.clamp_min(1)
    return float(var[good].mean()), int(good.sum())
for sigma in [float(a) for a in sys.argv[4].split(',')]:
    img = blur(imgs, sigma)
    print("sigma", sigma)
    steps_t = [-0.8, -0.4, -0.2, -0.1, 0.0, 0.1, 0.2, 0.4, 0.8]
    steps_r = [-4, -2, -1, -0.5, 0, 0.5, 1, 2, 4]
    for ax in range(3):
        vals = []
        for st in steps_t:
            T = gt.clone(); T[ax, 3] += st; vals.append(loss(T, img)[0])
        print(" t", "xyz"[ax], " ".join(f"{x*1e4:.1f}" for x in vals), "argmin", steps_t[int(np.argmin(vals))])
    for ax in range(3):
        vals = []
        for st in steps_r:
            w = torch.zeros(3, dtype=torch.float64); w[ax] = math.radians(st)
            T = gt.clone(); T[:3, :3] = rotvec_to_rotmat(w) @ gt[:3, :3]; vals.append(loss(T, img)[0])
        print(" r", "xyz"[ax], " ".join(f"{x*1e4:.1f}" for x in vals), "argmin", steps_r[int(np.argmin(vals))])
