"""A tiny training run shared by tests/test_train.py and tests/test_play.py (trained once per session)."""

from pathlib import Path

TINY = ["mode=PLS-RP", "num_envs=4", "num_steps_per_env=8", "max_iterations=2", "save_interval=1", "seed=3"]
_cache: dict = {}


def tiny_run(base: Path) -> Path:
    """Train 2 iterations of 4 envs x 8 steps into ``base/tiny_run`` (once) and return the run dir."""
    if "run" not in _cache:
        from balance import training

        run_dir = Path(base) / "tiny_run"
        _cache["run"] = training.main(TINY + [f"run_dir={run_dir}"])
    return _cache["run"]
