# Mean losses/bc per 50 cloning updates (1-200) and the held-out evaluations of run directories:
# python3 bc_windows.py RUN_DIR...
import json,sys
for path in sys.argv[1:]:
    w={}
    ev=[]
    for l in open(path+'/tb/metrics.jsonl'):
        d=json.loads(l)
        if 'eval' in d: ev.append((d['update'],d['eval']['successes'],d['eval']['episodes'])); continue
        if not isinstance(d.get('update'),dict): continue
        u=d['counters']['update']
        if u>200: continue
        k=(u-1)//50
        w.setdefault(k,[]).append(d['update']['bc_loss'])
    print(path, ' '.join('%.3f'%(sum(v)/len(v)) for k,v in sorted(w.items())), ev)
