import sys, numpy as np, torch, time
from soac.log.reader import read_log
from soac.calib.dataset import load_lidar, sample_lidar
from soac.calib.scan_match import build_targets, partner_frames, scan_consistency
from soac.geometry.se3 import quat_to_rotmat, rotvec_to_rotmat, make_transform, rotation_angle_deg, rotmat_to_rotvec
torch.set_num_threads(1)
log=read_log(sys.argv[1], time_bound_s=0.0)
lid=load_lidar(log,'velodyne',torch.device('cpu'))
tg=build_targets(lid,2048,12,torch.Generator().manual_seed(0))
Tw=log.trajectory(lid.t_rel.double()).double()
def pose(p): return quat_to_rotmat(torch.tensor(p.rotation,dtype=torch.float64)), torch.tensor(p.translation,dtype=torch.float64)
Rg,tgv=pose(log.ground_truth()['velodyne']); Rp,tp=pose(log.priors()['velodyne'])
w=torch.zeros(3,dtype=torch.float64,requires_grad=True); d=torch.zeros(3,dtype=torch.float64,requires_grad=True)
opt=torch.optim.Adam([{'params':[w],'lr':3e-3},{'params':[d],'lr':1e-2}])
g=torch.Generator().manual_seed(1)
t0=time.time()
gate=float(sys.argv[2]) if len(sys.argv)>2 else 2.0
for it in range(400):
    batch=sample_lidar(lid,2048,g); part=partner_frames(batch.frame,len(lid.t_rel),15,g)
    R=rotvec_to_rotmat(w)@Rp; t=tp+d
    g_=max(0.3, gate*(1-it/300))
    l,n=scan_consistency((Tw@make_transform(R,t)).float(),batch,part,tg,g_,0.1)
    opt.zero_grad(); l.backward(); opt.step()
    if it%50==49:
        with torch.no_grad():
            R=rotvec_to_rotmat(w)@Rp; t=tp+d
            e=rotmat_to_rotvec(R@Rg.T)
            # error axes expressed in camera frame
            print(it, f'{float(l):.3f} n={n} rot {float(rotation_angle_deg(R,Rg)):.3f} axes(deg) {np.degrees(e.numpy()).round(2)} trans cm {((t-tgv)*100).numpy().round(1)} {time.time()-t0:.0f}s')
