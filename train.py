"""Train a balance policy with PPO (rsl-rl): ``python train.py [task=balance] [mode=PLS-RP] [key=value ...]``.

Config: ``configs/config.yaml`` with the groups ``task/``, ``mode/`` (FA, FL, PA, PL, PLS-R, PLS-RP) and
``train/``, typed by :class:`balance.config.TrainConfig` (every default and its help): ``python train.py --help``
lists the groups and every setting with its default and description, ``python train.py --cfg job`` prints the
composed config. Common overrides: ``num_envs=``, ``seed=``, ``max_iterations=``,
``device=``, ``reward=reference``, ``board_attach=none``, ``schedule=fixed``, ``num_steps_per_env=``,
``run_dir=``, ``resume=<checkpoint or run dir>``. Bad input prints one ``error: ...`` line and exits 2.
``train=distill teacher=<checkpoint>`` distills a student (e.g. ``obs=deployable``) from a privileged PPO policy
instead of training with PPO.
``seeds=[1,2,3]`` trains one independent policy per seed on one env of 3 x ``num_envs`` worlds (each seed's run
equals ``seed=<s>`` trained alone; run dirs ``<run_dir>/s<seed>`` or ``runs/<mode>/<stamp>_s<seed>``; see
:mod:`balance.batched`). The logic lives in :mod:`balance.training`.
"""

import sys

import hydra
from omegaconf import DictConfig

from balance.config import CONFIG_DIR, UsageError, check_overrides, register, train_help

register()  # the schema (balance.config.schema) that configs/config.yaml names, before @hydra.main composes
HELP_FLAGS = ("--help", "-h")  # ours; Hydra's own stays at --hydra-help


@hydra.main(version_base="1.3", config_path=str(CONFIG_DIR), config_name="config")
def hydra_main(cfg: DictConfig) -> None:
    from hydra.core.hydra_config import HydraConfig

    from balance import training

    try:
        overrides = list(HydraConfig.get().overrides.task)
        check_overrides(overrides)  # also after Hydra's own flags (-m): +num_env=8 is no setting
        training.run(cfg, overrides)
    except UsageError as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(2)
    except KeyboardInterrupt:
        sys.exit(130)


def main() -> None:
    args = sys.argv[1:]
    if any(a in HELP_FLAGS for a in args):
        print(train_help())
        return
    if not any(a.startswith("-") for a in args):  # Hydra's own flags (--cfg, -m) go straight to Hydra
        from balance import training

        try:  # compose once up front so that a bad override is one clear line, not Hydra's report
            training.compose([a for a in args if not a.lstrip("+~").startswith("hydra.")])
        except UsageError as e:
            print(f"error: {e}", file=sys.stderr)
            sys.exit(2)
    hydra_main()


if __name__ == "__main__":
    main()
