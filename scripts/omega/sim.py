"""Environments whose state the ω study copies exactly (omega_mc.py's estimator steps from copies of the batch's
states): a Sim steps one environment and copies its state (MuJoCo's through its core), make_sim builds one and refuses
what cannot be copied, check_restorable proves a copy repeats the original step for step."""

import copy
import sys

import gymnasium as gym
import numpy as np

# gym.make's wrappers that keep no state of the episode but the TimeLimit's count, which a Sim keeps itself
STATELESS_WRAPPERS = ("TimeLimit", "OrderEnforcing", "PassiveEnvChecker")


def refuse(message: str):
    sys.exit(f"error: {message}")


# --- environments whose state is copied ------------------------------------------------------------------------------
class Sim:
    """One environment: gym.make's core env, with the TimeLimit's step count kept here so that a copy of the core
    (copy.deepcopy: its physical state and its random generator) and the count is the whole state of the episode."""

    def __init__(self, core: gym.Env, max_steps: int | None, env_id: str):
        self.core, self.max_steps, self.env_id, self.elapsed = core, max_steps, env_id, 0
        self.mujoco = type(getattr(core, "data", None)).__name__ == "MjData"  # its state is copied by copy_mujoco_state
        space = core.action_space
        self.discrete = isinstance(space, gym.spaces.Discrete)
        self.start = int(space.start) if self.discrete else 0
        self.low, self.high = (None, None) if self.discrete else (space.low, space.high)

    def reset(self, seed: int | None = None) -> np.ndarray:
        self.elapsed = 0
        return self.core.reset(seed=seed)[0]

    def env_action(self, action):
        """The policy's action as the env takes it: offset by Discrete's start, or clipped as gymnasium's ClipAction."""
        if self.discrete:
            return int(action) + self.start
        return np.clip(action, self.low, self.high)

    def step(self, action):
        """(obs, reward, terminated, truncated) for the policy's action; truncated at the time limit as TimeLimit."""
        obs, reward, terminated, truncated, _ = self.core.step(self.env_action(action))
        self.elapsed += 1
        truncated = bool(truncated) or (self.max_steps is not None and self.elapsed >= self.max_steps)
        return obs, float(reward), bool(terminated), truncated

    def copy(self) -> "Sim":
        twin = copy.copy(self)
        if self.mujoco:  # a released core if there is one: building a MuJoCo env leaks about 1 MiB (its constructor)
            spares = SPARE_CORES.setdefault(self.env_id, [])
            twin.core = spares.pop() if spares else copy.deepcopy(self.core)
            copy_mujoco_state(self.core, twin.core)
        else:
            twin.core = copy.deepcopy(self.core)
        return twin

    def release(self) -> None:
        """A copy no longer needed hands its MuJoCo core to the next copy (classic control's are left to the GC)."""
        if self.mujoco and self.core is not None:
            SPARE_CORES.setdefault(self.env_id, []).append(self.core)
        self.core = None


SPARE_CORES: dict[str, list] = {}  # MuJoCo cores released by Sim.release, by env id, for Sim.copy to reuse


def copy_mujoco_state(src, dst) -> None:
    """dst, a released core or a deep copy (a new env built from its constructor's arguments by gymnasium's EzPickle, at
    the model's initial state), takes the source's whole MjData (mj_copyData): time, positions, velocities,
    activations, controls, the solver's warm start and every derived quantity, which is all that mj_step and the env's
    reward read; and a copy of its random generator (the v4 and v5 locomotion tasks draw from it at reset only)."""
    import mujoco

    mujoco.mj_copyData(dst.data, dst.model, src.data)
    dst.np_random = copy.deepcopy(src.np_random)


def make_sim(env_id: str) -> Sim:
    try:
        env = gym.make(env_id)
    except gym.error.Error as e:
        refuse(f"--envs {env_id} cannot be made: {e}")
    wrapper = env
    while isinstance(wrapper, gym.Wrapper):
        if type(wrapper).__name__ not in STATELESS_WRAPPERS:
            refuse(
                f"{env_id}: gym.make wraps it in {type(wrapper).__name__}, whose state this tool cannot copy, "
                "so its true advantages cannot be estimated by Monte Carlo."
            )
        wrapper = wrapper.env
    return Sim(env.unwrapped, env.spec.max_episode_steps if env.spec else None, env_id)


NOT_RESTORABLE = (
    "{env_id}: its state cannot be restored exactly ({why}), so its true advantages cannot be "
    "estimated by Monte Carlo; use an environment whose state can be copied, such as CartPole-v1, "
    "Acrobot-v1 or MountainCarContinuous-v0."
)


def same_step(a, b) -> bool:
    return np.array_equal(np.asarray(a[0]), np.asarray(b[0])) and a[1:] == b[1:]


def check_restorable(env_id: str, steps: int = 200, seed: int = 0) -> None:
    """Refuse, in one sentence, an environment whose copy does not repeat its steps under the same actions."""
    sim = make_sim(env_id)
    sim.reset(seed=seed)
    space = sim.core.action_space
    space.seed(seed)
    for _ in range(5):  # not at the reset state only
        if any(sim.step(space.sample() - sim.start if sim.discrete else space.sample())[2:]):
            sim.reset()
    try:
        copies = [sim.copy(), sim.copy()]
    except Exception as e:
        refuse(NOT_RESTORABLE.format(env_id=env_id, why=f"copying it raises {type(e).__name__}"))
    actions = [space.sample() for _ in range(steps)]
    for action in actions:
        action = action - sim.start if sim.discrete else action
        original, first, second = (s.step(action) for s in [sim] + copies)
        if not (same_step(original, first) and same_step(first, second)):
            refuse(NOT_RESTORABLE.format(env_id=env_id, why="a copy given the same actions does not repeat its steps"))
        if original[2] or original[3]:
            break
