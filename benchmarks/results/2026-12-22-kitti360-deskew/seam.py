import numpy as np, torch
exec(open(__import__('pathlib').Path(__file__).with_name('dir.py')).read().split("rng=np.random")[0])
def side_gap(p, center, width=np.radians(4)):
    az=np.arctan2(p[:,1],p[:,0]); d=(az-center+np.pi)%(2*np.pi)-np.pi
    a=p[(d>0)&(d<width),:3]; b=p[(d<0)&(d>-width),:3]
    if len(a)<50 or len(b)<50: return np.nan
    D=torch.cdist(torch.from_numpy(a).float(),torch.from_numpy(b).float()).min(1).values.numpy()
    return np.median(D)
for mode in ['raw','cw','ccw']:
    out={c:[] for c in ['front0','rear_pi','left','right']}
    for k in range(3000,3025,2):
        p=scan(k); r=np.linalg.norm(p[:,:3],axis=1); p=p[(r>2)&(r<30)]
        s=float(traj.time_s(ts[k]))
        if mode!='raw': p=deskew(p, azimuth_times(p,10.0,clockwise=(mode=='cw')), traj, s, T)
        for c,ang in [('front0',0.0),('rear_pi',np.pi),('left',np.pi/2),('right',-np.pi/2)]:
            out[c].append(side_gap(p,ang))
    print(mode,{c:round(float(np.nanmedian(v)),3) for c,v in out.items()})
