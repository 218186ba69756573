"""Seed sweeps: train control modes x seeds, evaluate every final policy, aggregate Fig. 5, the 800-reward
threshold crossings and Table VI beside the paper's numbers.

::

    python -m balance.sweep modes=[PLS-R,PLS-RP] seeds=[1,2,3,4,5] max_iterations=763 out=results/repro runs=runs/sweep
    python -m balance.sweep out=results/repro max_iterations=2250     # later: extend the same sweep to ~295 M steps
    python -m balance.sweep status out=results/repro                   # what is trained / evaluated
    python -m balance.sweep aggregate out=results/repro                # only (re)write the figure, tables and README
    python -m balance.sweep compare sweeps=[results/repro,results/lr_fixed] labels=[adaptive,fixed] out=results/lr

Commands: ``run`` (the default), ``aggregate``, ``status``, ``compare`` (sweeps side by side, e.g. an ablation
trained as a sweep of its own: :mod:`balance.sweep.compare`). Options (``key=value``, train.py's syntax; ``--help``
lists the sweep's own, :class:`balance.config.SweepConfig`):

* ``modes=[...]`` (default: the sweep's recorded modes, else all six), ``seeds=[...]`` (default: each mode's
  recorded seeds, else ``[1,2,3,4,5]``, the paper's count), ``out=`` (default ``results/repro``), ``runs=``
  (default ``runs/sweep``; run dirs are ``<runs>/<mode>/s<seed>``), ``evaluate=false`` (train only),
  ``threshold=`` (default 800), ``stop_after_s=N`` (this command's time budget: after N s the batch in training
  stops with a checkpoint per seed and nothing new starts but the command's first batch; an evaluation under way
  finishes; rerun to continue);
* ``eval.<key>=``: play.py's options for the evaluation of each final policy (``eval.episodes=``,
  ``eval.tolerance_episodes=``, ``eval.num_envs=``, ``eval.push_dir=``, ``eval.scene.<key>=``, ...; defaults:
  play.py's, 2048 + 2048; :class:`balance.config.EvalConfig`);
* every other ``key=value`` is a train.py override (``num_envs=``, ``max_iterations=``, ``num_steps_per_env=``,
  ``device=``, ``board_attach=``, ...). ``reward=reference`` is the default here: the reward the reference code
  computed, the one behind the paper's Table VI and Fig. 5. ``mode``, ``seed``, ``run_dir`` and ``resume`` are
  the sweep's own business.

State: ``<out>/sweep.json`` (the manifest) records the runs folder, the sweep's train and eval settings, the
(mode, seed) members, every training chunk (iterations, device, card, wall time, git commit) and every evaluation.
The files stay the truth about progress: a (mode, seed) is *finished* when its run dir holds
``model_<max_iterations - 1>.pt`` (or later), *evaluated* when ``<run dir>/sweep_eval/eval.json`` belongs to its
latest checkpoint and to the current eval settings. Each finished, evaluated run is also copied (config, the
curve columns of metrics.csv, the evaluation, the final policy's weights without the optimizer state) to
``<out>/records/<mode>/s<seed>/``, kept with the results: a run whose run dir is gone (the runs folder is
machine-local) counts as its record says, finished and evaluated, and is not trained again (training it on needs
its run dir back, and is refused in one line); with other eval settings (another disturbance protocol, more
episodes) it is re-evaluated from the record's weights, into the record. After every training chunk each run's
latest checkpoint (weights and optimizer), config and full metrics.csv are also copied to
``<out>/ckpt/<mode>/s<seed>/``, until its record holds the final weights: a sweep folder alone continues an
unfinished run (a run command puts the kept checkpoint back into a run dir that lacks it, then resumes; without
the worlds' state beside it every world starts a new episode), and its curve counts in the figure and tables. Rerunning a command therefore skips finished runs, resumes
unfinished ones from their latest checkpoint, and a larger ``max_iterations`` continues finished ones. Fresh
seeds of a mode train in one seed-batched simulation (:func:`balance.batched.run_batched`); seeds that stand at
the same checkpoint resume together (:func:`balance.batched.resume_batched`). A rerun reuses the recorded
settings for every option it leaves out (without ``max_iterations=`` each run keeps its recorded target; a run
already longer than asked is kept as it is); an option that would change the recorded training protocol
(anything but ``max_iterations``, ``device``, ``console``, ``save_interval``) is refused once runs exist. Run one
sweep command at a time per ``out``/``runs`` (there is no lock). Ctrl-C exits 130; rerun to continue.

Outputs in ``out``: ``fig5.png`` (seed-averaged reward vs env steps, ±1 std, one line per mode, the 800 line),
``fig5_curves.csv``, ``curves_per_seed.csv``, ``thresholds.md``/``.csv``, ``table_vi.md``/``.csv``, ``per_seed.csv``,
``summary.json`` and ``README.md`` (protocol actually run, side by side with the paper, and what was not run). Bad
input: one ``error: ...`` line, exit 2.
"""

# The parts, each importing only those above it: common (names, defaults, the paper's numbers), options (the command
# line), manifest (sweep.json, run dirs, records), plan (settings and protocol checks), report (markdown), aggregation
# (curves, crossings, Table VI, the out folder's files), compare (several sweeps' figure and tables), orchestrate
# (training chunks, evaluations, status).

from __future__ import annotations

import sys

from .aggregation import aggregate, collect, first_crossing, mean_std, plot_fig5, read_metrics, seed_average, summarize
from .common import (
    DEFAULT_OUT,
    DEFAULT_REWARD,
    DEFAULT_RUNS,
    DEFAULT_SEEDS,
    EVAL_DIR,
    EVAL_EXCLUDED,
    EVAL_NON_PROTOCOL,
    FREE_KEYS,
    KEPT,
    MANIFEST,
    NON_PROTOCOL,
    PAPER_CROSSINGS,
    PAPER_EPISODES,
    PAPER_SEEDS,
    PAPER_STEPS,
    PAPER_TABLE_VI,
    RECORD_COLUMNS,
    RECORD_FILE,
    RECORDS,
    THRESHOLD,
)
from .compare import compare
from .manifest import (
    Manifest,
    keep_checkpoint,
    kept_dir_of,
    latest_iteration,
    read_record,
    record_dir_of,
    restore_kept,
    run_dir_of,
    run_state,
    write_record,
)
from .options import COMMANDS, RESERVED_KEYS, SWEEP_KEYS, USAGE, Args, parse_args
from .orchestrate import Budget, card_name, evaluate_mode, git_version, run_sweep, status, train_mode
from .plan import Settings, eval_options, protocol, protocol_diff, resolve_settings
from .report import render_readme, table_vi, threshold_table

__all__ = [
    "COMMANDS",
    "DEFAULT_OUT",
    "DEFAULT_REWARD",
    "DEFAULT_RUNS",
    "DEFAULT_SEEDS",
    "EVAL_DIR",
    "EVAL_EXCLUDED",
    "EVAL_NON_PROTOCOL",
    "FREE_KEYS",
    "KEPT",
    "MANIFEST",
    "NON_PROTOCOL",
    "PAPER_CROSSINGS",
    "PAPER_EPISODES",
    "PAPER_SEEDS",
    "PAPER_STEPS",
    "PAPER_TABLE_VI",
    "RECORDS",
    "RECORD_COLUMNS",
    "RECORD_FILE",
    "RESERVED_KEYS",
    "SWEEP_KEYS",
    "THRESHOLD",
    "USAGE",
    "Args",
    "Budget",
    "Manifest",
    "Settings",
    "aggregate",
    "card_name",
    "collect",
    "compare",
    "eval_options",
    "evaluate_mode",
    "first_crossing",
    "git_version",
    "keep_checkpoint",
    "kept_dir_of",
    "latest_iteration",
    "main",
    "mean_std",
    "parse_args",
    "plot_fig5",
    "protocol",
    "protocol_diff",
    "read_metrics",
    "read_record",
    "record_dir_of",
    "render_readme",
    "resolve_settings",
    "restore_kept",
    "run_dir_of",
    "run_state",
    "run_sweep",
    "seed_average",
    "status",
    "summarize",
    "table_vi",
    "threshold_table",
    "train_mode",
    "write_record",
]


def main(argv: list[str] | None = None) -> int:
    """``python -m balance.sweep``: returns the exit code (2 with one ``error: ...`` line for bad input, 130 on
    Ctrl-C)."""
    from .. import cli
    from ..config import SweepConfig

    def body(args: list[str]) -> None:
        args = parse_args(args)
        if args.command == "aggregate":
            aggregate(args.out, args.runs, args.threshold)
        elif args.command == "status":
            status(args)
        elif args.command == "compare":
            compare(args.sweeps, args.out, args.labels, args.modes, args.threshold)
        else:
            run_sweep(args)

    try:
        return cli.main(argv, USAGE, SweepConfig, body)
    except KeyboardInterrupt:
        print(
            "\ninterrupted; rerun the same command to continue (finished runs are kept, unfinished ones resume "
            "from their latest checkpoint)",
            file=sys.stderr,
        )
        return 130
