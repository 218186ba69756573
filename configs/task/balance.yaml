# @package _global_
# The balance task: Robinion2 on the board over the roller. Its common switches (reward, randomize, board_attach,
# max_episode_length, time_out, obs) sit at the top level, every other env and scene setting below env: and
# scene: (balance/config/schema.py TaskConfig, EnvSettings, SceneSettings); this task uses their defaults.
task: balance
