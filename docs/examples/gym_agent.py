"""A Gymnasium agent: ``tep_asm/Supervisory-v0`` (docs/plugging-in.md) over two scenarios.

The agent is the ``ProtectOnAlarm`` rule of ``my_supervisor.py`` read off the observation
instead of the summary document: on an active alarm switch on the first standing
protection that is off, else hold; and, beside it, a seeded random agent. Run it:

    python docs/examples/gym_agent.py [HORIZON_H]

It prints each episode's return, its length in steps and the benchmark's own endpoints.
"""

import sys

import gymnasium
import numpy as np

from scenarios.gym_env import COMPONENTS, DIAGNOSES, KINDS  # the orders of the action's Discrete fields

ENV_ID = "scenarios.gym_env:tep_asm/Supervisory-v0"  # importing the module registers the id


def protect_on_alarm(obs: dict, action_space: gymnasium.spaces.Dict) -> dict:
    """Hold, or activate a protection that is off while an alarm is active."""
    action = {name: (np.zeros(space.shape, space.dtype) if isinstance(space, gymnasium.spaces.Box)
                     else np.int64(0)) for name, space in action_space.spaces.items()}
    on = dict(zip(COMPONENTS, obs["protections_on"], strict=True))
    if int(obs["alarm_count"]) > 0:
        action["diagnosis"] = np.int64(DIAGNOSES.index("unknown"))
        for component in ("overrides", "trims"):
            if not on[component]:
                action["kind"], action["component"] = np.int64(KINDS.index("activate")), np.int64(
                    COMPONENTS.index(component))
                break
    else:
        action["diagnosis"] = np.int64(DIAGNOSES.index("none"))
    return action


def episode(env: gymnasium.Env, agent, seed: int) -> tuple[float, int, dict]:
    obs, info = env.reset(seed=seed)
    env.action_space.seed(seed)
    total, steps, done = 0.0, 0, False
    while not done:
        obs, reward, terminated, truncated, info = env.step(agent(obs, env.action_space))
        total, steps, done = total + reward, steps + 1, terminated or truncated
    return total, steps, info["endpoints"]


if __name__ == "__main__":
    horizon_h = float(sys.argv[1]) if len(sys.argv) > 1 else 12.0
    agents = {"protect-on-alarm": protect_on_alarm, "random": lambda obs, space: space.sample()}
    for scenario in ("A1", "S1"):
        env = gymnasium.make(ENV_ID, scenario=scenario, horizon_h=horizon_h)
        for name, agent in agents.items():
            total, steps, ends = episode(env, agent, seed=1)
            print(f"{scenario} {name}: return {total:.1f} over {steps} steps; in constraint {ends['success']}, "
                  f"trip {ends['trip_reason']}, shutdown ordered {ends['shutdown_ordered']}")
        env.close()
