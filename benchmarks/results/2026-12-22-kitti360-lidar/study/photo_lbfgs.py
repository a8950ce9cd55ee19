import sys, math, time, torch, numpy as np
from soac.geometry.se3 import rotmat_to_rotvec
def roma_rv(T):
    return (rotmat_to_rotvec(T[:3,:3] @ gt[:3,:3].T) * 180 / math.pi).numpy().round(3)
src = open(__import__('pathlib').Path(__file__).with_name('photo_eval.py')).read()
head = src.split("for zz in")[0]
head = head.replace('prior = pose_to_matrix(log.ground_truth()["velodyne"]).double()', 'prior = pose_to_matrix(log.priors()["velodyne"]).double()')
# strip the single-level setup; we rebuild per level
head = head.split("ds = levels[0]")[0] + "\n"
exec(head)
import torch.nn.functional as F
w = torch.zeros(3, dtype=torch.float64, requires_grad=True); dt = torch.zeros(3, dtype=torch.float64, requires_grad=True)
idx = torch.randint(P_all.shape[0], (B,), generator=g); P, Fi = P_all[idx], F_all[idx]
t0 = time.time()
for ds in levels:
    cam = load_camera(log, "image_00", ds, torch.device("cpu"))
    Tc_inv = invert(traj(cam.t_rel.double()))
    imgs = cam.images.permute(0, 3, 1, 2).double(); n, C, H, W = imgs.shape
    tall = imgs.permute(1, 0, 2, 3).reshape(1, C, n * H, W); pin = cam.pinhole
    exec(src.split("def L(w, dt):")[1].split("for zz in")[0].join(["def L(w, dt):", ""]) if False else "")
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
        return ((rob.sum(1) / cnt[:, 0].clamp_min(1)) * good).sum() / good.sum().clamp_min(1)
    opt = torch.optim.LBFGS([w, dt], lr=1, max_iter=steps, line_search_fn="strong_wolfe", tolerance_grad=1e-9, tolerance_change=1e-12)
    def closure():
        opt.zero_grad(); l = L(w, dt); l.backward(); return l
    opt.step(closure)
    with torch.no_grad():
        T = torch.eye(4, dtype=torch.float64); T[:3, :3] = rotvec_to_rotmat(w) @ prior[:3, :3]; T[:3, 3] = prior[:3, 3] + dt
        e = err(T); rv = roma_rv(T); print(f"ds {ds}: {e[0]:.3f} deg {e[1]:.2f} cm, rot-axis {rv} per-axis cm {((T[:3,3]-gt[:3,3])*100).numpy().round(1)} loss {float(L(w,dt)):.4f} {time.time()-t0:.0f}s", flush=True)
