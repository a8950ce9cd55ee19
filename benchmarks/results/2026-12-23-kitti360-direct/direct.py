import sys, numpy as np, torch, time
exec(open('scanopt.py').read().replace("for it in range(400)","for it in range(int(sys.argv[3]) if len(sys.argv)>3 else 400)"))
with torch.no_grad():
    RA=rotvec_to_rotmat(w)@Rp; tA=tp+d
src=open('mi.py').read().split("print('truth'")[0].replace("log = read_log(sys.argv[1], time_bound_s=0.0); ref='image_00'","ref='image_00'").replace("Rg,tg = pose(log.ground_truth()['velodyne'])","")
exec(src)
def err(R,t):
    e=rotmat_to_rotvec(R@Rg.T); return f'rot {float(rotation_angle_deg(R,Rg)):.3f} axes {np.degrees(e.numpy()).round(2)} trans {((t-tgv)*100).numpy().round(1)} |t| {float((t-tgv).norm()*100):.1f}'
print('after scan:', err(RA,tA))
x=np.zeros(6) # roll(deg) about cam z, pitch x, yaw y, tx,ty,tz (m)
def at(x):
    R=rotvec_to_rotmat(torch.tensor([np.radians(x[1]),np.radians(x[2]),np.radians(x[0])],dtype=torch.float64))@RA
    return R, tA+torch.tensor(x[3:],dtype=torch.float64)
dims=[int(c) for c in (sys.argv[4] if len(sys.argv)>4 else '0345')]
best=nmi(*at(x))
for step_r, step_t in ((2,0.2),(1,0.1),(0.5,0.05),(0.25,0.025),(0.1,0.01)):
    improved=True
    while improved:
        improved=False
        for dmn in dims:
            for sgn in (1,-1):
                y=x.copy(); y[dmn]+=sgn*(step_r if dmn<3 else step_t)
                v=nmi(*at(y))
                if v>best: best, x, improved = v, y, True
    print(f'step {step_r}: MI {best:.4f}', err(*at(x)), f'{time.time()-t0:.0f}s')
