"""A recording a newcomer brings: a smooth 3-channel motif of L frames, ten times
with random gaps of 5-40 frames and noise (std 0.1), as CSV with a header x,y,z.
Independent of stprim's own generator; used to measure `stprim train` defaults:

    python3 scripts/gapped_motif.py SEED L   # writes /tmp/nc/gapsSEED.csv, onsetsSEED.txt
    stprim train --input /tmp/nc/gapsSEED.csv --out d.json
"""
import os, sys
import numpy as np
os.makedirs('/tmp/nc', exist_ok=True)
seed=int(sys.argv[1]) if len(sys.argv)>1 else 0
L=int(sys.argv[2]) if len(sys.argv)>2 else 50
rng=np.random.default_rng(seed)
t=np.linspace(0,1,L)
motif=np.stack([np.sin(2*np.pi*t)*np.sin(np.pi*t)**2, np.cos(3*np.pi*t)*np.sin(np.pi*t), (t-0.5)*np.sin(np.pi*t)*2]).T*2
frames=[];onsets=[];pos=0
for k in range(10):
    gap=int(rng.integers(5,40)); frames.append(np.zeros((gap,3))); pos+=gap
    onsets.append(pos); frames.append(motif.copy()); pos+=L
frames.append(np.zeros((int(rng.integers(5,30)),3)))
Y=np.concatenate(frames); Y+=rng.normal(0,0.1,Y.shape)
with open(f'/tmp/nc/gaps{seed}.csv','w') as f:
    f.write('x,y,z\n')
    for r in Y: f.write(','.join(f'{v:.5f}' for v in r)+'\n')
open(f'/tmp/nc/onsets{seed}.txt','w').write(' '.join(map(str,onsets)))
print(len(Y), onsets)
