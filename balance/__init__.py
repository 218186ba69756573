"""Robinion2 humanoid balance-board RL on Newton, Warp and rsl-rl.

``balance.make_env(mode="PLS-R", num_envs=4096, device="cuda:0", **overrides)`` builds the env.
"""

from .modes import MODES, get_mode

__all__ = ["MODES", "get_mode", "make_env", "BalanceEnv", "EnvConfig"]


def __getattr__(name):  # keep `import balance` light: torch, warp and newton load on first use
    if name in ("make_env", "BalanceEnv", "EnvConfig"):
        from . import env

        return getattr(env, name)
    raise AttributeError(name)
