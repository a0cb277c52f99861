"""The MPC and a random policy on the same Gymnasium episodes (tubeherd[gym]).

python examples/gym_mpc_vs_random.py [OUT_DIR]
"""

import sys

import gymnasium as gym

from tubeherd.envs import MPCPolicy, RandomPolicy, rollout

env = gym.make("tubeherd.envs:tubeherd/TubeHerd-v0", scenario="demo")
mpc = rollout(env, MPCPolicy(env), seed=1)  # the commands of tubeherd run demo --seed 1
rnd = rollout(env, RandomPolicy(env.action_space, seed=1), seed=1)
for name, ep in (("MPC", mpc), ("random", rnd)):
    print(f"{name}: {ep.outcome} after {ep.t:.1f} s, return {ep.ret:.1f}")
env.close()
sys.exit(0 if mpc.outcome == "delivered" else 1)
