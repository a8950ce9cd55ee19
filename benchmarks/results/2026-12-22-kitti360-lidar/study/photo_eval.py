import sys, math, torch, numpy as np
exec(open(__import__('pathlib').Path(__file__).with_name('photo_opt.py')).read().split("t0 = time.time()")[0].replace("prior = pose_to_matrix(log.priors()[\"velodyne\"]).double()","prior = pose_to_matrix(log.ground_truth()[\"velodyne\"]).double()"))
import torch.nn.functional as F
ds = levels[0]
cam = load_camera(log, "image_00", ds, torch.device("cpu"))
Tc_inv = invert(traj(cam.t_rel.double()))
imgs = cam.images.permute(0, 3, 1, 2).double(); n, C, H, W = imgs.shape
tall = imgs.permute(1, 0, 2, 3).reshape(1, C, n * H, W); pin = cam.pinhole
idx = torch.randint(P_all.shape[0], (B,), generator=g); P, Fi = P_all[idx], F_all[idx]
def L(w, dt):
    R = rotvec_to_rotmat(w) @ prior[:3, :3]; t = prior[:3, 3] + dt; A = Tl[Fi]
    pw = (A[:, :3, :3] @ (R @ P.T).T[..., None]).squeeze(-1) + (A[:, :3, :3] @ t[:, None]).squeeze(-1) + A[:, :3, 3]
    offs = torch.arange(-J, J + 1); j = (Fi[:, None] + offs[None]).clamp(0, n - 1)
    okj = ((Fi[:, None] + offs[None]) >= 0) & ((Fi[:, None] + offs[None]) < n)
    Ti = Tc_inv[j]; pc = (Ti[..., :3, :3] @ pw[:, None, :, None]).squeeze(-1) + Ti[..., :3, 3]
    z = pc[..., 2]; u = pin.fx * pc[..., 0] / z.clamp_min(1e-3) + pin.cx; v = pin.fy * pc[..., 1] / z.clamp_min(1e-3) + pin.cy
    ok = okj & (z > 1.0) & (u > 0) & (u < W - 1) & (v > 0) & (v < H - 1)
    grid = torch.stack([u / (W - 1) * 2 - 1, (v + j * H) / (n * H - 1) * 2 - 1], -1)
    c = F.grid_sample(tall, grid.view(1, -1, 1, 2), align_corners=True)[0, :, :, 0].T.view(*u.shape, C)
    M = ok.double()[..., None]; cnt = M.sum(1); good = (cnt[:, 0] >= 3).double()
    mean = (c * M).sum(1) / cnt.clamp_min(1); res = ((c - mean[:, None]) ** 2 * M).sum(-1)
    rob = torch.log1p(res / scale_c)
    return ((rob.sum(1) / cnt[:, 0].clamp_min(1)) * good).sum() / good.sum().clamp_min(1), int(good.sum())
for zz in [-0.4, -0.2, 0, 0.2, 0.4, 0.8]:
    l, ng = L(torch.zeros(3, dtype=torch.float64), torch.tensor([0, 0, zz], dtype=torch.float64)); print(zz, float(l), ng)
w0 = torch.zeros(3, dtype=torch.float64, requires_grad=True); d0 = torch.zeros(3, dtype=torch.float64, requires_grad=True)
l, _ = L(w0, d0); l.backward(); print("grad w", w0.grad.numpy(), "grad t", d0.grad.numpy())
