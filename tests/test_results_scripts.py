"""The analysis scripts under results/ that committed numbers come from still run on the committed checkpoints."""

import os
import subprocess
import sys
from pathlib import Path

import torch

from balance.modes import get_mode

ROOT = Path(__file__).resolve().parents[1]


def test_action_saturation_reports_every_action_of_a_committed_checkpoint():
    """results/paper_budget/action_saturation.py on a committed PLS-RP checkpoint (2 worlds x 4 steps): one row per
    action of the mode, shares in [0, 1], and the checkpoint's own std per action."""
    ckpt = "results/paper_budget/records/PLS-RP/s1/model_2249.pt"
    out = subprocess.run(
        [sys.executable, "results/paper_budget/action_saturation.py", "2", "4", ckpt],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=600,
        env=dict(os.environ, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}"),
    )
    assert out.returncode == 0, out.stderr[-2000:]
    rows = [r.split("|")[1:-1] for r in out.stdout.splitlines() if r.startswith("| ") and "_joint" in r]
    std = torch.load(ROOT / ckpt, weights_only=False, map_location="cpu")["actor_state_dict"]["distribution.std_param"]
    assert [r[0].strip() for r in rows] == list(get_mode("PLS-RP").actions)
    for r, s in zip(rows, std.tolist()):
        share, mean_abs, largest, got_std = (float(x) for x in r[1:])
        assert 0.0 <= share <= 1.0 and 0.0 <= mean_abs <= largest + 0.05
        assert abs(got_std - s) <= 5e-4
