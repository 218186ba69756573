# @package _global_
# Teacher-student distillation (rsl-rl 5.5.1's Distillation, DAgger-style): the student acts (its own mean plus
# fixed noise of std init_std), the teacher -- a trained policy with the privileged Table III actor observation --
# labels every visited state with its action, and the student regresses those actions from its own observation
# (obs=deployable: on-board sensors only). Start from PPO's settings, then:
#   python train.py mode=PLS-R obs=deployable env.obs_history=8 train=distill teacher=<checkpoint or run dir>
defaults:
  - ppo
  - _self_

algo: distill
teacher: null  # required: a checkpoint (or run dir) of the same mode trained with obs=paper
teacher_model: null  # filled at the start from the teacher's config (hidden_dims, activation, obs_normalization,
                     # init_std), so that a resumed run rebuilds the teacher without its file
max_iterations: 300  # 300 x 32 x 4096 = 39 M env steps
learning_rate: 1.0e-3  # Adam; constant unless learning_rate_final is set
learning_rate_final: null  # e.g. 1.0e-4: linear decay from learning_rate (iteration 0) to this (the last iteration);
                           # the student then settles instead of following each rollout's errors
num_learning_epochs: 2  # passes over each rollout
gradient_length: 4  # rollout steps (of num_envs transitions each) per optimizer step: 2 x 32 / 4 = 16 per iteration
loss_type: mse  # mse | huber, on the actions
init_std: 0.1  # the student's action noise while it collects (fixed: the loss trains the mean only)
