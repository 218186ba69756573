# @package _global_
# PPO (rsl-rl 5.5.1) as in the paper's Table II and the reference's rl_games config (shared/docs §10).
algo: ppo
max_iterations: 2250  # Table II "PPO epochs": PPO iterations (2250 x 32 x 4096 = 295 M steps)
num_steps_per_env: 32  # horizon per env and iteration (reference horizon_length)
save_interval: 50  # iterations between checkpoints (the last one is always saved)
learning_rate: 3.0e-5  # Table II; with schedule=adaptive only the starting value
schedule: adaptive  # adaptive: rsl-rl's KL schedule with desired_kl; fixed: the reference's constant rate
desired_kl: 0.008  # Table II "KL threshold"
clip_param: 0.2  # Table II
entropy_coef: 0.0  # Table II
gamma: 0.99  # Table II
lam: 0.95  # Table II (GAE lambda)
num_learning_epochs: 4  # reference mini_epochs
mini_batch_size: 32768  # Table II "PPO batch size" (a mini-batch); count = max(1, num_envs * horizon // this)
num_mini_batches: null  # null: from mini_batch_size; an integer overrides it
value_loss_coef: 1.0  # rl_games 0.5 * critic_coef 2 = 1.0 on the squared error, as rsl-rl's 1.0
max_grad_norm: 1.0  # rsl-rl always clips (the reference does not: truncate_grads False)
use_clipped_value_loss: true  # reference clip_value True
normalize_advantage_per_mini_batch: false
hidden_dims: [256, 128, 64]  # actor and critic (paper Fig. 2)
activation: elu
obs_normalization: true  # actor and critic (reference normalize_input)
init_std: 1.0  # reference sigma_init 0 (log std) -> std 1
init_at_random_ep_len: false  # the reference starts every episode at step 0
torch_compile_mode: null  # null: eager; default | max-autotune-no-cudagraphs: torch.compile actor and critic
ppo_update: graph  # rsl_rl: rsl-rl's PPO.update; sync_free: the same update without host syncs per mini-batch
                   # (balance/fast_ppo.py; fused Adam, rounding-level differences); graph: sync_free with one
                   # mini-batch step replayed from a CUDA graph (CUDA only; sync_free elsewhere). graph: the
                   # update 3.4x faster than rsl_rl's on an H200 (results/speed/)
