import glob, numpy as np, gymnasium as gym
from stable_baselines3 import DQN
m = DQN.load(glob.glob('/root/.cache/gsrl/policy/*/model.zip')[0], device='cpu')
half = np.array([0.9, 0.07]); rng = np.random.default_rng(0)
def run(seed, bias=np.zeros(2), noise=0.0):
    env = gym.make('MountainCar-v0'); o,_ = env.reset(seed=seed); R=0
    while True:
        x = o + bias*half + noise*half*rng.standard_normal(2)
        a,_ = m.predict(x.astype(np.float32), deterministic=True)
        o,r,t,tr,_ = env.step(int(a)); R+=r
        if t or tr: return R
base=[run(10000+i) for i in range(10)]
print('source', base, np.mean(base))
for b in [0.002,0.005,0.01]:
    for d in [np.array([1,0]),np.array([0,1]),np.array([-1,0]),np.array([0,-1])]:
        rs=[run(10000+i,bias=b*d) for i in range(10)]
        print('bias',b,d, np.mean(rs), [int(r) for r in rs])
for nz in [0.002,0.005,0.01]:
    print('noise',nz, np.mean([np.mean([run(10000+i,noise=nz) for i in range(10)]) for _ in range(3)]))
