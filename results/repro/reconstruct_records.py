"""One-off: the sweep records (``records/<mode>/s<seed>/``, see ``balance/sweep/``) of the runs that finished
before the sweep kept records -- FA, FL, PA and PL, seeds 1 and 2 (2026-12-12) -- rebuilt from
what this folder had committed, because their run dirs (ignored, machine-local) were lost with that checkout.

    python results/repro/reconstruct_records.py          # writes records/{FA,FL,PA,PL}/s{1,2}/, then checks them

Sources, all committed here before this script ran:

* ``per_seed.csv``: each seed's evaluation (iteration, reward / steps / tolerance mean and std, episodes);
* ``curves_per_seed.csv``: each seed's training curve (``mean_reward`` at each iteration's env steps);
* ``logs/share2_h100.log.gz``: the evaluations' console lines (failures, time-outs, censored pushes, wall times),
  checked against ``per_seed.csv`` to the digits printed;
* ``sweep.json``: the training overrides, targets and the evaluations' times and card.

``config.yaml`` is composed from ``sweep.json``'s overrides by the code of the commit that ran this (the PPO, env and
scene keys of ``configs/`` and ``balance/training.py`` are unchanged since f404f31, the commit that started these
runs; keys added since, e.g. ``algo``, have their defaults). ``eval.json`` holds the fields above only, and says
``"reconstructed"``; ``record.json`` says where each file came from. Nothing is invented: a field the sources do
not hold is left out.
"""

from __future__ import annotations

import csv
import gzip
import json
import re
import sys
from dataclasses import asdict
from pathlib import Path

HERE = Path(__file__).resolve().parent
sys.path.insert(0, str(HERE.parents[1]))

from omegaconf import OmegaConf  # noqa: E402

from balance import sweep  # noqa: E402
from balance.runs import write_yaml  # noqa: E402
from balance.sweep.common import _now, _write_json  # noqa: E402
from balance.sweep.plan import _compose  # noqa: E402
from balance.train_config import num_mini_batches  # noqa: E402

MODES = ("FA", "FL", "PA", "PL")
SEEDS = (1, 2)
PER_IT = 4096 * 32  # env steps per iteration and seed (sweep.json: 4096 envs per seed x 32 steps)
SOURCE = "reconstructed by results/repro/reconstruct_records.py (the run dir was lost with its checkout)"

HEAD = re.compile(
    r"runs/sweep/(\w+)/s(\d+)/model_(\d+)\.pt: mode (\w+), iteration (\d+), board_attach (\w+), reward "
    r"(\w+); (\d+) envs on (\S+), randomize=(\w+)"
)
VAL = re.compile(
    r"validation: (\d+) episodes, reward (-?[\d.]+) ± ([\d.]+), steps ([\d.]+) ± ([\d.]+) \((\d+) failures, "
    r"(\d+) time-outs\) in ([\d.]+) s"
)
TOL = re.compile(
    r"tolerance: (\d+) episodes, ([\d.]+) ± ([\d.]+) N \((\w+), (\d+) step pushes; censored (\d+)\) in "
    r"([\d.]+) s"
)


def console_evals() -> dict:
    """(mode, seed) -> what the evaluation printed (the last evaluation of that seed in the log)."""
    lines = gzip.decompress((HERE / "logs" / "share2_h100.log.gz").read_bytes()).decode().splitlines()
    out, key = {}, None
    for ln in lines:
        if m := HEAD.search(ln):
            key = (m.group(1), int(m.group(2)))
            out[key] = {
                "iteration": int(m.group(3)),
                "board_attach": m.group(6),
                "reward": m.group(7),
                "num_envs": int(m.group(8)),
                "device": m.group(9),
                "randomize": m.group(10) == "True",
            }
        elif key and (m := VAL.search(ln)):
            out[key]["validation"] = [float(x) for x in m.groups()]
        elif key and (m := TOL.search(ln)):
            out[key]["tolerance"] = list(m.groups())
        elif key and ln.startswith(f"| {key[0]} |"):
            out[key]["table_vi_row"] = ln.strip()
    return out


def main() -> int:
    man = json.loads((HERE / "sweep.json").read_text())
    per = {(r["mode"], int(r["seed"])): r for r in csv.DictReader(open(HERE / "per_seed.csv", newline=""))}
    curves = {}
    for r in csv.DictReader(open(HERE / "curves_per_seed.csv", newline="")):
        curves.setdefault((r["mode"], int(r["seed"])), []).append((int(r["env_steps"]), r["mean_reward"]))
    con = console_evals()
    evals = {(e["mode"], e["seed"]): e for e in man["evaluations"]}
    opts = sweep.eval_options(man.get("eval_overrides") or {})
    options = {k: v for k, v in asdict(opts).items() if k not in sweep.EVAL_EXCLUDED}
    overrides = list((man.get("train_overrides") or {}).values())
    for m in MODES:
        target = man["targets"][f"{m}/s1"]
        base = _compose(overrides + [f"max_iterations={target}"], m)
        for s in SEEDS:
            p, c, e = per[(m, s)], con[(m, s)], evals[(m, s)]
            it = int(p["eval_iteration"])
            assert it == c["iteration"] == e["iteration"] == target - 1 == int(p["iterations"]) - 1, (m, s)
            v, t = c["validation"], c["tolerance"]
            # the console's rounded numbers are per_seed.csv's
            for got, want in (
                (v[1], p["reward_mean"]),
                (v[2], p["reward_std"]),
                (v[3], p["steps_mean"]),
                (v[4], p["steps_std"]),
                (float(t[1]), p["tolerance_mean"]),
                (float(t[2]), p["tolerance_std"]),
            ):
                assert abs(got - float(want)) <= 0.051, (m, s, got, want)
            assert int(v[0]) == int(p["validation_episodes"]) and int(t[0]) == int(p["tolerance_episodes"])
            rec = sweep.record_dir_of(HERE, m, s)
            (rec / sweep.EVAL_DIR).mkdir(parents=True, exist_ok=True)
            rows = sorted(curves[(m, s)])
            assert [x for x, _ in rows] == [PER_IT * (i + 1) for i in range(target)], (m, s)
            with open(rec / "metrics.csv", "w", newline="") as f:
                w = csv.writer(f)
                w.writerow(["iteration", "env_steps", "mean_reward"])
                w.writerows([i, x, y] for i, (x, y) in enumerate(rows))
            cfg = dict(base, seed=s, seeds=None, device=c["device"], run_dir=f"runs/sweep/{m}/s{s}")
            cfg["num_mini_batches"] = num_mini_batches(OmegaConf.create(cfg), int(cfg["num_envs"]))  # as batched.py
            write_yaml(rec / "config.yaml", cfg)
            eval_json = {
                "reconstructed": SOURCE + "; from per_seed.csv and the evaluation's console lines in "
                "logs/share2_h100.log.gz",
                "checkpoint": f"runs/sweep/{m}/s{s}/model_{it}.pt",
                "iteration": it,
                "run_dir": f"runs/sweep/{m}/s{s}",
                "mode": m,
                "board_attach": c["board_attach"],
                "reward": c["reward"],
                "train_seed": s,
                "seed": s,
                "device": c["device"],
                "num_envs": c["num_envs"],
                "randomize": c["randomize"],
                "deterministic": True,
                "sampling": opts.sampling,
                "scene_overrides": {},
                "sensor_overrides": {},
                "validation": {
                    "episodes": int(v[0]),
                    "max_episode_length": opts.max_episode_length,
                    "reward_mean": float(p["reward_mean"]),
                    "reward_std": float(p["reward_std"]),
                    "steps_mean": float(p["steps_mean"]),
                    "steps_std": float(p["steps_std"]),
                    "failures": int(v[5]),
                    "time_outs": int(v[6]),
                    "wall_time_s": v[7],
                },
                "tolerance": {
                    "episodes": int(t[0]),
                    "push_dir": t[3],
                    "push_duration_steps": int(t[4]),
                    "push_interval_steps": opts.push_interval,
                    "push_increment_n": opts.push_increment,
                    "tolerance_mean": float(p["tolerance_mean"]),
                    "tolerance_std": float(p["tolerance_std"]),
                    "censored": int(t[5]),
                    "wall_time_s": float(t[6]),
                },
                "table_vi_row": c.get("table_vi_row"),
                "created": e["created"],
            }
            _write_json(rec / sweep.EVAL_DIR / "eval.json", eval_json)
            _write_json(rec / sweep.EVAL_DIR / "options.json", options)
            _write_json(
                rec / sweep.RECORD_FILE,
                {
                    "mode": m,
                    "seed": s,
                    "iteration": it,
                    "env_steps": PER_IT * (it + 1),
                    "source": SOURCE,
                    "run_dir": f"../../runs/sweep/{m}/s{s}",
                    "created": _now(),
                    "files": {
                        "metrics.csv": "curves_per_seed.csv (iteration = env_steps / 131072 - 1; the other "
                        "columns were not committed)",
                        "config.yaml": "composed from sweep.json's train_overrides by the current code",
                        "sweep_eval/eval.json": "per_seed.csv + logs/share2_h100.log.gz",
                        "sweep_eval/options.json": "play.py's defaults (sweep.json: no eval overrides)",
                    },
                },
            )
            print(
                f"{m} s{s}: {rec.relative_to(HERE)} (iteration {it}, {len(rows)} curve points, "
                f"reward {float(p['reward_mean']):.1f}, steps {float(p['steps_mean']):.1f}, "
                f"tolerance {float(p['tolerance_mean']):.1f} N)"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
