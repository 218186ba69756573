"""One rank of ``torchrun --standalone --nproc_per_node=2 tests/_two_ranks.py OUT``, on the CPU (gloo), for
tests/test_distributed.py: a few worlds of its own (seed 3 + rank) trained by the runner train.py builds, with
what the tests compare written to ``OUT/rank<r>.pt``:

- ``seed``, ``first_obs``: the env's seed and its first observation;
- ``updates[<ppo_update>]``, for ``rsl_rl`` and ``graph`` (on the CPU the sync-free update), two iterations each:
  per update the algorithm's state and learning rate before and after, the rollout batch, the RNG state its
  mini-batches are drawn from, its losses, and the runner's train config; rank 0's ``metrics.csv`` is in
  ``OUT/<ppo_update>/``;
- ``steps[<ppo_update>]``: per env step the rewards, dones, time-outs and env log vector;
- ``stopped``: the (iteration, signal) each rank stopped at when a SIGTERM reached rank 1 alone, in the middle of
  iteration 1; ``stopped_budget``: the same when rank 0 alone was past its ``stop_after_s``.
"""

import copy
import os
import signal
import sys
from pathlib import Path

import torch

from balance import distributed, make_env
from balance.logger import StopSignals, StopTraining
from balance.runner import BalanceRunner
from balance.train_config import compose, env_overrides, rslrl_config, seed_everything, typed

SETTINGS = ["mode=PLS-RP", "num_envs=4", "num_steps_per_env=8", "num_mini_batches=2", "seed=3", "device=cpu"]


def record_updates(alg, seen: list) -> None:
    """Wrap ``alg.update`` to append what each update started from and ended with to ``seen``."""
    update = alg.update

    def recorded():
        st = alg.storage
        before = {
            "state": copy.deepcopy(alg.save()),
            "lr": alg.learning_rate,
            "rng": torch.get_rng_state(),  # the update's first draw is its mini-batch permutation
            "batch": {
                "obs": st.observations.clone(),
                "actions": st.actions.clone(),
                "values": st.values.clone(),
                "returns": st.returns.clone(),
                "actions_log_prob": st.actions_log_prob.clone(),
                "advantages": st.advantages.clone(),
                "distribution_params": tuple(p.clone() for p in st.distribution_params),
            },
        }
        losses = update()
        seen.append({**before, "after": copy.deepcopy(alg.save()), "lr_after": alg.learning_rate, "losses": losses})
        return losses

    alg.update = recorded


def main(out: Path) -> None:
    info = distributed.dist_info()
    tree = typed(compose(SETTINGS))
    seed = distributed.rank_seed(tree.seed, info)
    seed_everything(seed)
    env = make_env(mode=tree.mode, num_envs=tree.num_envs, device="cpu", **{**env_overrides(tree), "seed": seed})
    result = {"seed": env.cfg.seed, "first_obs": env.get_observations().clone(), "updates": {}, "steps": {}}

    step, steps, kill_at = env.step, [], None

    def recorded_step(actions):
        obs, rew, dones, extras = step(actions)
        steps.append(
            {
                "rewards": rew.clone(),
                "dones": dones.clone(),
                "time_outs": extras["time_outs"].clone(),
                "log": extras["log"].vector.clone(),
            }
        )
        if kill_at is not None and len(steps) == kill_at:
            os.kill(os.getpid(), signal.SIGTERM)
        return obs, rew, dones, extras

    env.step = recorded_step

    def runner(update: str, name: str) -> BalanceRunner:
        t = typed(compose([*SETTINGS, f"ppo_update={update}"]))
        return BalanceRunner(
            env, rslrl_config(t, t.num_envs), log_dir=str(out / name) if info.is_main else None, device="cpu", config=t
        )

    for update in ("rsl_rl", "graph"):
        r, seen, steps = runner(update, update), [], []
        record_updates(r.alg, seen)
        r.learn(2)
        for u in seen:
            u["cfg"] = r.cfg
        result["updates"][update], result["steps"][update] = seen, steps

    def stopped(r: BalanceRunner):
        try:
            with r.logger.stop_signals:
                r.learn(5)
        except StopTraining as e:
            return tuple(e.args)

    # a SIGTERM that reaches rank 1 alone, at its third step of iteration 1: both ranks stop after iteration 1
    r, steps = runner("graph", "signal"), []
    kill_at = tree.num_steps_per_env + 3 if info.rank == 1 else None
    r.logger.stop_signals = StopSignals(announce=False)
    result["stopped"] = stopped(r)
    # stop_after_s passed on rank 0 alone: both ranks stop after iteration 0
    r, kill_at = runner("graph", "budget"), None
    r.logger.stop_signals = StopSignals(announce=False)
    r.logger.stop_at = 0.0 if info.is_main else None
    result["stopped_budget"] = stopped(r)
    torch.save(result, out / f"rank{info.rank}.pt")
    distributed.finish(info)


if __name__ == "__main__":
    main(Path(sys.argv[1]))
