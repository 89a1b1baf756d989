"""Environments a researcher might bring, registered when this module is imported, so that the gymnasium form
`--env-id custom_envs:OffsetActions-v0` must import it first (the tests put tests/ on PYTHONPATH)."""

import gymnasium as gym
import numpy as np


class OffsetActions(gym.Env):
    """Discrete(2, start=5): any action outside {5, 6} raises, so an offset that is never added cannot go unseen."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Discrete(2, start=5)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        if int(action) not in (5, 6):
            raise ValueError(f"action {action} is outside Discrete(2, start=5)")
        return np.zeros(1, np.float32), float(action == 6), False, False, {}


class Line(gym.Env):
    """A continuous toy: reward -|action|."""

    observation_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)
    action_space = gym.spaces.Box(-1.0, 1.0, (1,), np.float32)

    def reset(self, seed=None, options=None):
        super().reset(seed=seed)
        return np.zeros(1, np.float32), {}

    def step(self, action):
        return np.zeros(1, np.float32), -float(np.abs(action).sum()), False, False, {}


class OtherObservations(OffsetActions):
    def __init__(self, space):
        self.observation_space, self.action_space = space, gym.spaces.Discrete(2)

    def reset(self, seed=None, options=None):
        return self.observation_space.sample(), {}


gym.register("OffsetActions-v0", entry_point=OffsetActions, max_episode_steps=10)
gym.register("Line-v0", entry_point=Line, max_episode_steps=10)
gym.register(
    "DictObs-v0",
    entry_point=OtherObservations,
    max_episode_steps=10,
    kwargs=dict(space=gym.spaces.Dict({"x": gym.spaces.Box(-1, 1, (1,))})),
)
gym.register(
    "DiscreteObs-v0", entry_point=OtherObservations, max_episode_steps=10, kwargs=dict(space=gym.spaces.Discrete(3))
)
