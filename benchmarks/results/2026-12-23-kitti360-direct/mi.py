import sys, time, numpy as np, torch, torch.nn.functional as F
from soac.log.reader import read_log
from soac.geometry.se3 import quat_to_rotmat, rotvec_to_rotmat, rotation_angle_deg
torch.set_num_threads(2)
log = read_log(sys.argv[1], time_bound_s=0.0); ref='image_00'
cam = log.camera(ref)
K = torch.tensor([[cam.intrinsics.fx,0,cam.intrinsics.cx],[0,cam.intrinsics.fy,cam.intrinsics.cy],[0,0,1]],dtype=torch.float64)
H,W = cam.height, cam.width
n = min(len(log.frames[ref]),len(log.frames['velodyne'])); print(len(log.frames[ref]),len(log.frames['velodyne']), log.frames[ref][0].t_us, log.frames['velodyne'][0].t_us)
def pose(p): return quat_to_rotmat(torch.tensor(p.rotation,dtype=torch.float64)), torch.tensor(p.translation,dtype=torch.float64)
Rg,tg = pose(log.ground_truth()['velodyne'])
imgs=torch.stack([torch.tensor(log.load_image(ref,k)).double().mean(-1)/255 for k in range(n)])
P=[];I=[]
for k in range(n):
    p=torch.tensor(log.load_points('velodyne',k)).double()
    keep=(p[:,0]>2)&(p[:,:3].norm(dim=1)<40)
    P.append(p[keep,:3]); I.append(p[keep,3])
B=32
def nmi(R,t,s=1):
    js=[]; a=[];b=[]
    for k in range(n):
        q=P[k]@R.T+t; z=q[:,2]; uv=(q@K.T)[:,:2]/z.clamp_min(1e-3)[:,None]
        vis=(z>1)&(uv[:,0]>=0)&(uv[:,0]<W-1)&(uv[:,1]>=0)&(uv[:,1]<H-1)
        u=uv[vis].round().long(); a.append(imgs[k][u[:,1],u[:,0]]); b.append(I[k][vis])
    a=torch.cat(a); b=torch.cat(b)
    ia=(a*B).clamp(0,B-1).long(); ib=(b.clamp(0,0.99)*B).long()
    h=torch.zeros(B,B,dtype=torch.float64); h.index_put_((ia,ib),torch.ones_like(a),accumulate=True)
    h=h/h.sum(); pa=h.sum(1); pb=h.sum(0)
    Ha=-(pa[pa>0]*pa[pa>0].log()).sum(); Hb=-(pb[pb>0]*pb[pb>0].log()).sum(); Hab=-(h[h>0]*h[h>0].log()).sum()
    return float(Ha+Hb-Hab)
print('truth', nmi(Rg,tg))
for ax in range(3):
    print('t',ax,' '.join(f'{nmi(Rg,tg+torch.eye(3,dtype=torch.float64)[ax]*d):.4f}' for d in (-0.4,-0.2,-0.1,-0.05,0.05,0.1,0.2,0.4)))
for ax in range(3):
    print('r',ax,' '.join(f'{nmi(rotvec_to_rotmat(torch.eye(3,dtype=torch.float64)[ax]*np.radians(d))@Rg,tg):.4f}' for d in (-4,-2,-1,-0.5,0.5,1,2,4)))
