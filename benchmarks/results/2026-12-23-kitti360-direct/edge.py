import sys, time, numpy as np, torch, torch.nn.functional as F
from soac.log.reader import read_log
from soac.geometry.se3 import quat_to_rotmat, rotvec_to_rotmat, rotation_angle_deg
torch.set_num_threads(2)
log = read_log(sys.argv[1], time_bound_s=0.0)
cam = log.camera('image_00'); ref='image_00'
K = torch.tensor([[cam.intrinsics.fx,0,cam.intrinsics.cx],[0,cam.intrinsics.fy,cam.intrinsics.cy],[0,0,1]],dtype=torch.float32)
H,W = cam.height, cam.width
n = min(len(log.frames[ref]), len(log.frames['velodyne']))
def pose(p):
    R = quat_to_rotmat(torch.tensor(p.rotation,dtype=torch.float64)); t=torch.tensor(p.translation,dtype=torch.float64)
    return R,t
gt = log.ground_truth()['velodyne']; Rg,tg = pose(gt)
pr = log.priors()['velodyne']; Rp,tp = pose(pr)
print('prior err', float(rotation_angle_deg(Rp,Rg)), float((tp-tg).norm()))
t0=time.time()
imgs=[]
for k in range(n):
    im = torch.tensor(log.load_image(ref,k)).float().mean(-1)/255
    imgs.append(im)
imgs=torch.stack(imgs)[:,None]  # n,1,H,W
# edge: max abs diff to 8 neighbours
pad=F.pad(imgs,(1,1,1,1),mode='replicate')
E=torch.zeros_like(imgs)
for dy in (0,1,2):
    for dx in (0,1,2):
        if dy==1 and dx==1: continue
        E=torch.maximum(E,(pad[:,:,dy:dy+H,dx:dx+W]-imgs).abs())
def blur(x,s):
    r=int(3*s); g=torch.exp(-torch.arange(-r,r+1).float()**2/(2*s*s)); g/=g.sum()
    x=F.conv2d(F.pad(x,(r,r,0,0),mode='replicate'),g.view(1,1,1,-1))
    return F.conv2d(F.pad(x,(0,0,r,r),mode='replicate'),g.view(1,1,-1,1))
pts=[];wts=[]
for k in range(n):
    p=torch.tensor(log.load_points('velodyne',k)[:,:3]).float()
    r=p.norm(dim=1)
    az=torch.atan2(p[:,1],p[:,0])
    d_prev=torch.zeros_like(r); d_next=torch.zeros_like(r)
    ok_prev=torch.zeros_like(r,dtype=torch.bool); ok_next=ok_prev.clone()
    da=(az[1:]-az[:-1]).abs()
    cont=da<np.radians(1.0)
    d_prev[1:]=torch.where(cont,r[:-1]-r[1:],0); d_next[:-1]=torch.where(cont,r[1:]-r[:-1],0)
    w=torch.clamp(torch.maximum(d_prev,d_next),min=0)
    keep=(w>0.5)&(p[:,0]>1.0)&(r<40)
    pts.append(p[keep]); wts.append(w[keep].clamp(max=5)**0.5)
print('points per frame', [len(x) for x in pts][:5], 'prep', time.time()-t0)
def objective(D, R, t):
    tot=0.
    for k in range(n):
        q=(pts[k].double()@R.T+t).float()
        z=q[:,2]; uv=(q@K.T)[:,:2]/z.clamp_min(1e-3)[:,None]
        vis=(z>0.5)&(uv[:,0]>=0)&(uv[:,0]<W-1)&(uv[:,1]>=0)&(uv[:,1]<H-1)
        g=torch.stack([uv[:,0]/(W-1)*2-1, uv[:,1]/(H-1)*2-1],-1)
        v=F.grid_sample(D[k:k+1],g[None,None],align_corners=True)[0,0,0]
        tot=tot+(v*wts[k]*vis).sum()/wts[k].sum()
    return tot/n
sigmas=[float(s) for s in sys.argv[2].split(',')] if len(sys.argv)>2 else [16,8,4,2,1]
Ds={}
for s in sigmas:
    D=blur(E,s); D=D/D.mean(dim=(2,3),keepdim=True); Ds[s]=D
mode=sys.argv[3] if len(sys.argv)>3 else 'opt'
if mode=='land':
    for s in sigmas:
        base=float(objective(Ds[s],Rg,tg))
        row=[]
        for ax in range(3):
            vals=[]
            for dv in (-0.4,-0.2,-0.1,0.1,0.2,0.4):
                dt=torch.zeros(3,dtype=torch.float64); dt[ax]=dv
                vals.append(float(objective(Ds[s],Rg,tg+dt)))
            row.append(' '.join(f'{v:.3f}' for v in vals))
        for ax in range(3):
            vals=[]
            for dv in (-4,-2,-1,1,2,4):
                w=torch.zeros(3,dtype=torch.float64); w[ax]=np.radians(dv)
                vals.append(float(objective(Ds[s],rotvec_to_rotmat(w)@Rg,tg)))
            row.append(' '.join(f'{v:.3f}' for v in vals))
        print(f'sigma {s}: truth {base:.3f}'); [print('   ',r) for r in row]
else:
    w=torch.zeros(3,dtype=torch.float64,requires_grad=True); d=torch.zeros(3,dtype=torch.float64,requires_grad=True)
    for s in sigmas:
        opt=torch.optim.Adam([{'params':[w],'lr':0.004},{'params':[d],'lr':0.02}])
        for it in range(int(sys.argv[4]) if len(sys.argv)>4 else 100):
            R=rotvec_to_rotmat(w)@Rp; t=tp+d
            loss=-objective(Ds[s],R,t)
            opt.zero_grad(); loss.backward(); opt.step()
        with torch.no_grad():
            R=rotvec_to_rotmat(w)@Rp; t=tp+d
            print(f'sigma {s}: J {-float(loss):.3f} err {float(rotation_angle_deg(R,Rg)):.3f} deg {float((t-tg).norm())*100:.1f} cm  {time.time()-t0:.0f}s', (t-tg).numpy().round(3))
