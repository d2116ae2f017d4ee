"""The PettingZoo ParallelEnv wrapper."""

import numpy as np
from pettingzoo.test import parallel_api_test

from murmur_env import MurmurParallelEnv


def test_parallel_api_test_passes():
    parallel_api_test(MurmurParallelEnv("narrow", agents=4, seed=3, max_ticks=80), num_cycles=200)
    parallel_api_test(MurmurParallelEnv("free", agents=2, seed=1), num_cycles=600)


def play(seed):
    env = MurmurParallelEnv("sparse", agents=3, seed=0, max_ticks=50)
    obs, _ = env.reset(seed=seed)
    out = [obs]
    rng = np.random.default_rng(0)
    while env.agents:
        acts = {a: np.concatenate([[rng.integers(0, 27)], rng.integers(0, 2, 32)]) for a in env.agents}
        obs, rew, term, trunc, info = env.step(acts)
        out.append((obs, rew, term, trunc))
    return out


def test_same_seed_same_episode_and_episodes_end():
    a, b = play(4), play(4)
    assert len(a) == len(b) and len(a) <= 51
    for x, y in zip(a[1:], b[1:]):
        for d1, d2 in zip(x, y):
            assert d1.keys() == d2.keys()
            for k in d1:
                np.testing.assert_array_equal(d1[k], d2[k])
    final_term, final_trunc = a[-1][2], a[-1][3]
    assert all(final_term[k] or final_trunc[k] for k in final_term)
