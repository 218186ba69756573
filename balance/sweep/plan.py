"""The plan of a sweep command: its options merged with the manifest's recorded settings, the train.py configs
composed and checked, the evaluation options, and the refusal of anything that would change the training protocol
of runs that exist (:func:`resolve_settings`)."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from ..config import ConfigError, EvalConfig, parse_options
from ..modes import MODES
from ..runs import UsageError
from .common import DEFAULT_REWARD, DEFAULT_RUNS, DEFAULT_SEEDS, NON_PROTOCOL, _shown
from .manifest import Manifest, _run_config, run_state
from .options import Args


# ---------------------------------------------------------------------------------------------------- the protocol
def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict):
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = list(v) if isinstance(v, tuple) else v
    return out


def protocol(config: dict) -> dict:
    """The flattened training config without per-seed, per-machine and bookkeeping keys."""
    return {k: v for k, v in _flat(config).items() if k.split(".")[0] not in NON_PROTOCOL}


def protocol_diff(a: dict, b: dict) -> list[tuple[str, object, object]]:
    """Keys (present in both) in which two protocols differ."""
    pa, pb = protocol(a), protocol(b)
    return [(k, pa[k], pb[k]) for k in sorted(set(pa) & set(pb)) if pa[k] != pb[k]]


# ---------------------------------------------------------------------------------------------------- the plan
@dataclass
class Settings:
    out: Path
    runs: Path
    modes: list
    plan: dict  # mode -> the seeds this command trains and evaluates
    max_iterations: int | None  # the command's max_iterations= (None: each member's recorded target)
    targets: dict  # (mode, seed) -> max_iterations for this command's members
    train_overrides: dict  # key -> "key=value" (protocol + free keys but device)
    device: str | None  # the command's device= (None: auto)
    eval_overrides: dict
    evaluate: bool
    threshold: float
    configs: dict  # mode -> composed config (dict) of a fresh run of that mode


def _compose(overrides: list[str], mode: str) -> dict:
    from .. import train_config

    cfg = train_config.compose(list(overrides) + [f"mode={mode}"])
    return train_config.record(train_config.typed(cfg))  # every check run


def _check_env_config(config: dict) -> None:
    from omegaconf import OmegaConf

    from .. import train_config
    from ..env import EnvConfig

    try:
        EnvConfig.from_dict(
            {
                "mode": config["mode"],
                "num_envs": int(config["num_envs"]),
                **train_config.env_overrides(OmegaConf.create(config)),
            }
        )
    except (ValueError, TypeError) as e:
        raise UsageError(str(e).splitlines()[0]) from None


def eval_options(eval_overrides: dict, device: str | None = None) -> EvalConfig:
    """The play.py options (:class:`balance.config.EvalConfig`) of the sweep's evaluations, every value checked."""
    items = list(eval_overrides.values())
    if device is not None and "device" not in eval_overrides:
        items.append(f"device={device}")
    try:
        return parse_options(items, EvalConfig)
    except ConfigError as e:
        raise UsageError(f"eval.{e}") from None


def resolve_settings(args: Args, man: Manifest) -> Settings:
    """The command's options merged with the manifest's recorded ones, checked against the runs on disk."""
    d = man.data
    runs = args.runs.resolve() if args.runs else (man.runs or Path(DEFAULT_RUNS).resolve())
    if args.runs and man.runs and args.runs.resolve() != man.runs:
        raise UsageError(
            f"runs={args.runs} differs from this sweep's runs folder {man.runs} ({man.path}); "
            "leave runs= out or use another out="
        )
    recorded = dict(d.get("train_overrides") or {})
    given = {k: v for k, v in args.train.items() if k != "device"}
    merged = dict(recorded)
    merged.update(given)
    if "reward" not in merged:
        merged["reward"] = f"reward={DEFAULT_REWARD}"
    max_it = merged.pop("max_iterations", None)
    members = man.members()
    modes = args.modes or [m for m in MODES if m in {x for x, _ in members}] or list(MODES)
    all_seeds = sorted({s for _, s in members}) or list(DEFAULT_SEEDS)
    # seeds= given: those for every mode; else each mode's recorded seeds (a new mode: all the sweep's seeds)
    plan = {
        m: list(args.seeds) if args.seeds else (sorted(s for x, s in members if x == m) or all_seeds) for m in modes
    }
    device = args.train["device"].split("=", 1)[1] if "device" in args.train else None
    over = list(merged.values()) + ([max_it] if max_it else [])
    configs = {m: _compose(over + ([f"device={device}"] if device else []), m) for m in modes}
    for c in configs.values():
        _check_env_config(c)
    max_iterations = int(next(iter(configs.values()))["max_iterations"]) if max_it else None
    default_it = int(next(iter(configs.values()))["max_iterations"])  # configs/' value when max_it is not given
    targets = {
        (m, s): max_iterations if max_iterations is not None else (man.target(m, s) or default_it)
        for m in modes
        for s in plan[m]
    }
    # a rerun must not change the protocol of runs that exist
    out = args.out.resolve()
    trained = [(m, s) for m, s in man.members() if run_state(runs, m, s, 0, out=out)["iteration"] is not None]
    if trained and recorded:
        for m in {m for m, _ in trained} & set(configs):
            old = _compose(list(recorded.values()), m)
            diff = protocol_diff(old, configs[m])
            if diff:
                k, a, b = diff[0]
                raise UsageError(
                    f"{k}={b} differs from this sweep's {k}={a} ({man.path}); keep the sweep's settings "
                    "(leave the option out) or start another sweep with a new out= and runs="
                )
    ev = dict(d.get("eval_overrides") or {})
    ev.update(args.eval)
    opts = eval_options(ev, device)  # check now, before any training
    for m in modes:
        for s in plan[m]:
            x = run_state(runs, m, s, targets[(m, s)], opts, out=out)
            rd = x["source"]
            # runs on disk (with or without a manifest) must have been trained with this protocol
            if x["iteration"] is not None and (rd / "config.yaml").is_file():
                diff = protocol_diff(_run_config(rd), configs[m])
                if diff:
                    k, a, b = diff[0]
                    raise UsageError(
                        f"{rd} was trained with {k}={a}, this sweep asks for {k}={b}; use the run's "
                        "settings or another runs= folder"
                    )
            if not x["record_only"]:
                continue
            # a run known only from its record cannot train on; without its final weights, not be evaluated again
            what = (
                f"{m} s{s}: {x['run_dir']} holds no checkpoint, only this sweep's record of its {x['iterations']} "
                f"iterations ({_shown(rd)}"
                + (", with the final weights only" if x["checkpoint"].is_file() else "")
                + ")"
            )
            if not x["finished"]:
                raise UsageError(
                    f"{what}, so it cannot train on to {x['target']}; bring the run dir back, or delete "
                    "the record to train it again from 0"
                )
            if args.evaluate and not x["evaluated"] and not x["checkpoint"].is_file():
                raise UsageError(
                    f"{what}, evaluated with other eval settings than this command's; keep the sweep's "
                    "eval settings, bring the run dir back, or delete the record to train it again"
                )
    return Settings(
        out=out,
        runs=runs,
        modes=modes,
        plan=plan,
        max_iterations=max_iterations,
        targets=targets,
        train_overrides=merged,
        device=device,
        eval_overrides=ev,
        evaluate=args.evaluate,
        threshold=args.threshold,
        configs=configs,
    )
