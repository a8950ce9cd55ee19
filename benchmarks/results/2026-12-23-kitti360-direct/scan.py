import sys, numpy as np, torch
from soac.log.reader import read_log
from soac.calib.dataset import load_lidar, sample_lidar
from soac.calib.scan_match import build_targets, partner_frames, scan_consistency, matched_distances
from soac.geometry.se3 import quat_to_rotmat, rotvec_to_rotmat, make_transform
torch.set_num_threads(1)
log=read_log(sys.argv[1], time_bound_s=0.0)
lid=load_lidar(log,'velodyne',torch.device('cpu'))
g=torch.Generator().manual_seed(0)
tg=build_targets(lid,2048,12,g)
traj=log.trajectory
Tw=traj(lid.t_rel.double()).double()
gt=log.ground_truth()['velodyne']
Rg=quat_to_rotmat(torch.tensor(gt.rotation,dtype=torch.float64)); tgv=torch.tensor(gt.translation,dtype=torch.float64)
batch=sample_lidar(lid,20000,torch.Generator().manual_seed(1))
part=partner_frames(batch.frame,len(lid.t_rel),int(sys.argv[2]) if len(sys.argv)>2 else 15,torch.Generator().manual_seed(2))
def L(R,t):
    X=make_transform(R,t)
    poses=Tw@X
    l,n=scan_consistency(poses.float(),batch,part,tg,0.5,0.1)
    r,keep=matched_distances(poses.float(),batch,part,tg,0.5)
    return float(l), n, float(r.abs().median())
print('truth',L(Rg,tgv))
E=torch.eye(3,dtype=torch.float64)
for ax in range(3):
    print('t',ax,[round(L(Rg,tgv+E[ax]*d)[0],4) for d in (-0.4,-0.2,-0.1,0.1,0.2,0.4)])
for ax in range(3):
    print('r',ax,[round(L(rotvec_to_rotmat(E[ax]*np.radians(d))@Rg,tgv)[0],4) for d in (-2,-1,-0.5,-0.25,0.25,0.5,1,2)])
