# python train.py [task=balance] [mode=PLS-R] [train=ppo|distill] [key=value ...]
# Every setting, its default and its one-line help live in balance/config/schema.py (TrainConfig: the ppo_schema
# entry below; train=distill: DistillTrainConfig); the files here hold the groups and only what differs from those
# defaults. Any key can be overridden as key=value; `python train.py --help` lists every setting with its default
# and help, `python train.py --cfg job` prints the composed config.
# Groups: task/ (env settings), mode/ (the six control modes), train/ (ppo: PPO; distill: a student distilled
# from a privileged teacher=<checkpoint>).
defaults:
  - ppo_schema  # first: balance/config/schema.py TrainConfig types every value merged after it
  - train: ppo
  - task: balance
  - mode: PLS-R
  - _self_
  - override hydra/job_logging: none
  - override hydra/hydra_logging: none

# Hydra must not chdir nor write outputs/, .hydra/ or log files into the working directory.
hydra:
  run:
    dir: .
  sweep:
    dir: runs/multirun
    subdir: ${hydra.job.num}
  output_subdir: null
  job:
    chdir: false
