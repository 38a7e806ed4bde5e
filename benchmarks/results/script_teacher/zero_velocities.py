"""Scratch diagnostic: zero the velocity entries of the Dictstate observation."""

import gymnasium as gym
import numpy as np


def velocity_index(n_slots):
    idx = list(range(5, 10))
    for i in range(n_slots):
        idx += list(range(10 + 15 * i + 9, 10 + 15 * i + 15))
    return np.array(idx)


class ZeroVelocities(gym.ObservationWrapper):
    def __init__(self, env):
        super().__init__(env)
        n = (env.observation_space["observation"].shape[0] - 10) // 15
        self.idx = velocity_index(n)

    def observation(self, obs):
        obs = dict(obs)
        o = np.array(obs["observation"], copy=True)
        o[self.idx] = 0.0
        obs["observation"] = o
        return obs
