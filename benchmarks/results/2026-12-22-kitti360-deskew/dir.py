import numpy as np, torch
from pathlib import Path
from soac.convert.kitti360 import read_cam0_to_world, read_timestamps, _read_calib, _read_plain_matrix
from soac.convert.common import homogeneous, trajectory as mk_traj
from soac.convert.deskew import azimuth_times, deskew
from soac.geometry.trajectory import Trajectory
root=Path('/work/shared/data/kitti360-sample'); seq='2013_05_28_drive_0000_sync'
poses=read_cam0_to_world(root/'data_poses'/seq/'cam0_to_world.txt')
ts=read_timestamps(root/'data_2d_raw'/seq/'image_00'/'timestamps.txt')
ks=sorted(poses)
samp=mk_traj([ts[k] for k in ks],[poses[k] for k in ks])
traj=Trajectory(samp.t_us,samp.translations,samp.quats_wxyz)
persp=_read_calib(root/'calibration'/'perspective.txt')
R00=homogeneous(np.array(persp['R_rect_00']).reshape(3,3))
T=R00@np.linalg.inv(homogeneous(_read_plain_matrix(root/'calibration'/'calib_cam_to_velo.txt',3,4)))
def scan(k):
    return np.fromfile(root/'data_3d_raw'/seq/'velodyne_points'/'data'/f'{k:010d}.bin',dtype='<f4').reshape(-1,4)
def world(k, mode):
    p=scan(k); r=np.linalg.norm(p[:,:3],axis=1); p=p[(r>3)&(r<25)]
    s=float(traj.time_s(ts[k]))
    if mode!='raw':
        p=deskew(p, azimuth_times(p,10.0,clockwise=(mode=='cw')), traj, s, T)
    Tw=(traj(torch.tensor([s],dtype=torch.float64))[0].numpy()@T)
    return p[:,:3]@Tw[:3,:3].T+Tw[:3,3]
def nn(a,b):
    a=torch.from_numpy(a).float(); b=torch.from_numpy(b).float(); out=[]
    for i in range(0,len(a),1000): out.append(torch.cdist(a[i:i+1000],b).min(1).values)
    return torch.cat(out).numpy()
rng=np.random.default_rng(0)
print('rear only')
def world2(k, mode):
    p=scan(k); r=np.linalg.norm(p[:,:3],axis=1); p=p[(r>3)&(r<25)]
    s=float(traj.time_s(ts[k]))
    az=np.abs(np.arctan2(p[:,1],p[:,0]))
    if mode!='raw':
        p=deskew(p, azimuth_times(p,10.0,clockwise=(mode=='cw')), traj, s, T)
    Tw=(traj(torch.tensor([s],dtype=torch.float64))[0].numpy()@T)
    return p[:,:3]@Tw[:3,:3].T+Tw[:3,3], az
for mode in ['raw','cw','ccw']:
    res=[]
    for k in range(3000,3022,3):
        a,az=world2(k,mode); b,_=world2(k+1,mode)
        a=a[az>2.2]; a=a[rng.choice(len(a),2000,replace=False)]
        d=nn(a,b); res.append(np.mean(d[d<1.0]))
    print(mode, np.round(res,4), np.mean(res))
