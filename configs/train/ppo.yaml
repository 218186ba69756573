# @package _global_
# PPO (rsl-rl 5.5.1) as in the paper's Table II and the reference's rl_games config (shared/docs §10): the
# defaults of balance/config/schema.py PPOConfig.
algo: ppo
