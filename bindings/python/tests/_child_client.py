"""Child process of test_processes.py: one gymnasium CartPole session on the daemon named in
argv[1], seed argv[2]; checks every action against its own linear L-layer and prints one JSON
line with what it saw."""

from __future__ import annotations

import json
import sys

import gymnasium as gym
import numpy as np

import rsca
import rsca.gymnasium

instance, seed = sys.argv[1], int(sys.argv[2])
# Each child has its own L-layer (mirror images), so answers cannot be confused.
sign = 1.0 if seed % 2 == 0 else -1.0
W = sign * np.array([[0.0, -0.1, -1.0, -0.5], [0.0, 0.1, 1.0, 0.5]], dtype=np.float32)
env = gym.make("CartPole-v1")
mismatches = 0
steps = 0
returns = []
with rsca.Client.for_env(
    env,
    instance=instance,
    seed=seed,
    gate="always_fast",
    l_layer=(W, np.zeros(2)),
    warmup_steps=1_000_000,
) as c:
    for episode in range(5):
        obs, _ = env.reset(seed=seed * 100 + episode)
        a = c.reset(obs)
        ret = 0.0
        while True:
            mismatches += int(a != int(np.argmax(W @ obs)))
            obs, r, term, trunc, _ = env.step(a)
            ret += r
            steps += 1
            a = c.step(obs, r, term, trunc)
            if a is None:
                break
        returns.append(ret)
    session = c.session_id
print(
    json.dumps({"session": session, "steps": steps, "mismatches": mismatches, "returns": returns}),
    flush=True,
)
