"""Tiny training runs trained once per pytest run: a PPO run shared by tests/test_train.py and tests/test_play.py,
and the PLS-R teacher of the distillation tests (tests/test_distill.py, tests/test_recurrent.py)."""

from pathlib import Path

TINY = ["mode=PLS-RP", "num_envs=4", "num_steps_per_env=8", "max_iterations=2", "save_interval=1", "seed=3"]
#: the distillations' privileged PPO teacher (its base run: a recurrent teacher adds the RNN settings)
TEACHER = ["mode=PLS-R", "num_envs=8", "num_steps_per_env=8", "max_iterations=2", "device=cpu", "seed=4"]
_cache: dict = {}


def tiny_run(base: Path) -> Path:
    """Train 2 iterations of 4 envs x 8 steps into ``base/tiny_run`` (once) and return the run dir."""
    if "run" not in _cache:
        from balance import training

        run_dir = Path(base) / "tiny_run"
        _cache["run"] = training.main(TINY + [f"run_dir={run_dir}"])
    return _cache["run"]


def tiny_teacher(base: Path) -> Path:
    """Train :data:`TEACHER` into ``base/teacher`` (once per pytest run; the tests only read it); return the run
    dir."""
    if "teacher" not in _cache:
        from balance import training

        _cache["teacher"] = training.main(TEACHER + [f"run_dir={Path(base) / 'teacher'}"])
    return _cache["teacher"]
