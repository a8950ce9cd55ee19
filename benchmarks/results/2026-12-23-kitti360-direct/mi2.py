exec(open('mi.py').read().split("print('truth'")[0])
import sys
maxr=float(sys.argv[2])
for k in range(n):
    keep=P[k].norm(dim=1)<maxr
    P[k]=P[k][keep]; I[k]=I[k][keep]
print('points', sum(len(p) for p in P))
print('truth', nmi(Rg,tg))
for ax in range(3):
    print('t',ax,' '.join(f'{nmi(Rg,tg+torch.eye(3,dtype=torch.float64)[ax]*d):.4f}' for d in (-0.4,-0.2,-0.1,-0.05,0.05,0.1,0.2,0.4)))
print('r',2,' '.join(f'{nmi(rotvec_to_rotmat(torch.eye(3,dtype=torch.float64)[2]*np.radians(d))@Rg,tg):.4f}' for d in (-2,-1,-0.5,-0.25,0.25,0.5,1,2)))
