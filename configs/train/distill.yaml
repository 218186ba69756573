# @package _global_
# Teacher-student distillation (rsl-rl 5.5.1's Distillation, DAgger-style): the student acts (its own mean plus
# fixed noise of std init_std), the teacher -- a trained policy with the privileged Table III actor observation --
# labels every visited state with its action, and the student regresses those actions from its own observation
# (obs=deployable: on-board sensors only). PPO's settings with the differences of balance/config/schema.py
# DistillConfig (fewer iterations and epochs, a higher constant learning rate, a small fixed action noise; teacher,
# teacher_model, learning_rate_final, gradient_length, loss_type):
#   python train.py mode=PLS-R obs=deployable env.obs_history=8 train=distill teacher=<checkpoint or run dir>
defaults:
  - /distill_schema  # DistillTrainConfig: PPO's schema with the settings of distillation
  - _self_

algo: distill
