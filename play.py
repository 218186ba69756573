"""Evaluate a trained balance policy: ``python play.py <checkpoint.pt | run_dir> [key=value ...]``.

Runs the paper's evaluation (§III-A): validation episodes (reward, steps alive) and the disturbance-tolerance
test, deterministic and without domain randomization; writes eval.json and table_vi.md into
<run dir>/eval/model_<it>/ (model_<it>-<the options that differ>/ for other settings, or out_dir=) and prints the
Table VI row; export=true writes <run dir>/exported/model_<it>/ with its manifest.json. Options (``key=value``,
:class:`balance.config.EvalConfig`): episodes=, tolerance_episodes=, num_envs=, device=, seed=, mode=, randomize=,
push_protocol=ours|reference, push_duration_s=1/120, push_dir=horizontal|3d, push_duration=, video=true
(video_frames=), record_usd=true, export=true, out_dir=, scene.<key>=. ``python play.py --help`` lists them all with
their defaults. The logic lives in :mod:`balance.player`.
"""

import sys

from balance.player import main

if __name__ == "__main__":
    sys.exit(main())
