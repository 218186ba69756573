# python train.py [task=balance] [mode=PLS-R] [train=ppo|distill] [key=value ...]
# Every key below (and in the chosen task/mode/train files) can be overridden as key=value; `python train.py
# --cfg job` prints the composed config. Groups: task/ (env settings), mode/ (the six control modes), train/ (ppo:
# PPO; distill: a student distilled from a privileged teacher=<checkpoint>).
defaults:
  - task: balance
  - mode: PLS-R
  - train: ppo
  - _self_
  - override hydra/job_logging: none
  - override hydra/hydra_logging: none

seed: 42  # seeds torch, numpy, python's random and the env (before the env is built)
seeds: null  # a list, e.g. [1,2,3]: seed-batched training, one policy and num_envs worlds per seed, one env
             # (balance/batched.py); each seed's run equals seed=<that seed> trained alone
device: null  # null: cuda:0 when there is one, else cpu (with a warning)
num_envs: 4096
run_dir: null  # null: runs/<mode>/<YYYYmmdd-HHMMSS>_s<seed>
resume: null  # a checkpoint (model_<it>.pt) or a run directory (its latest checkpoint); reuses that run's config
console: line  # line: one console line per iteration; full: rsl-rl's block as well
stop_after_s: null  # wall seconds: after the iteration that passes it, save a checkpoint and stop (exit 0);
                    # `resume=` continues. Kept in the run's config (a resume stops again; stop_after_s=null not)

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
