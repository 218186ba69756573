"""The typed config tree (balance/config.py): one default per setting, the schema Hydra composes with, the
documented overrides, one-line errors with did-you-mean, saved run configs read back, and the key=value parser."""

import dataclasses
import glob
import re
import subprocess
import sys
from pathlib import Path

import pytest
import torch
import yaml
from omegaconf import OmegaConf

from balance import config as C
from balance import training
from balance.modes import MODES

ROOT = Path(__file__).resolve().parents[1]


def _flat(d: dict, prefix: str = "") -> dict:
    out = {}
    for k, v in d.items():
        if isinstance(v, dict) and v:
            out.update(_flat(v, f"{prefix}{k}."))
        else:
            out[f"{prefix}{k}"] = v
    return out


# ---------------------------------------------------------------------------------------------------- the tree
def test_the_yaml_files_hold_only_the_groups():
    """configs/ names the groups and the key each group's file sets; every value is a dataclass default."""
    assert sorted(p.stem for p in (ROOT / "configs" / "mode").glob("*.yaml")) == sorted(MODES)
    sets = {"task": {"task"}, "mode": {"mode"}, "train": {"algo", "defaults"}}
    for path in (ROOT / "configs").rglob("*.yaml"):
        data = yaml.safe_load(path.read_text()) or {}
        group = path.parent.name
        allowed = sets.get(group, {"defaults", "hydra"})
        assert set(data) <= allowed, (path, set(data) - allowed)
        if group == "mode":
            assert data["mode"] == path.stem
    assert yaml.safe_load((ROOT / "configs" / "config.yaml").read_text())["defaults"][0] == "ppo_schema"


def test_the_composed_defaults_are_the_dataclass_defaults():
    for overrides, schema in (([], C.TrainConfig), (["train=distill"], C.DistillTrainConfig)):
        cfg = C.compose(overrides)
        assert OmegaConf.get_type(cfg) is schema
        composed = OmegaConf.to_container(cfg)
        default = OmegaConf.to_container(OmegaConf.structured(schema()))
        assert composed == default
        tree = C.to_object(cfg)
        assert type(tree) is schema and tree == schema()
    assert C.DistillTrainConfig().algo == "distill" and C.TrainConfig().algo == "ppo"
    d = C.DistillTrainConfig()
    assert (d.max_iterations, d.learning_rate, d.num_learning_epochs, d.init_std) == (300, 1e-3, 2, 0.1)
    for m in MODES:
        assert C.to_object(C.compose([f"mode={m}"])).mode == m


def test_every_default_is_written_once():
    """A default of the training tree appears as a literal only in balance/config/: not in the YAML files nor in
    the scene, env and MJCF modules that held copies of it, nor in the training modules that read the tree."""
    files = [ROOT / "train.py"] + [
        ROOT / "balance" / f
        for f in (
            "scene.py",
            "env.py",
            "mjcf.py",
            "train_config.py",
            "training.py",
            "batched.py",
            "runner.py",
            "logger.py",
        )
    ]
    yaml_text = "\n".join(p.read_text() for p in (ROOT / "configs").rglob("*.yaml"))
    code = "\n".join(p.read_text() for p in files)
    own = "\n".join(p.read_text() for p in sorted((ROOT / "balance" / "config").glob("*.py")))
    checked = 0
    for cls in (C.SceneSettings, C.SceneConfig, C.EnvSettings, C.EnvConfig, C.PPOConfig, C.RunConfig):
        for f in dataclasses.fields(cls):
            default = f.default
            if not isinstance(default, (bool, int, float, str)) or default in ("", None):
                continue
            text = (
                {True: "true", False: "false"}.get(default, str(default))
                if isinstance(default, bool)
                else repr(default)
                if isinstance(default, str)
                else str(default)
            )
            if f.name not in ("mode", "algo"):  # the key a group's file selects
                assert not re.search(rf"^\s*{f.name}:\s*{re.escape(text.strip(chr(39)))}\b", yaml_text, re.M), f.name
            value = rf"['\"]{re.escape(default)}['\"]" if isinstance(default, str) else re.escape(repr(default))
            field_or_constant = rf"^\s*{f.name}\s*(:[^=\n]+)?=\s*{value}(?![\w.])"
            parameter = rf"def \w+\([^)]*\b{f.name}\s*(:[^=,)]+)?=\s*{value}\s*[,)]"
            assert not re.search(field_or_constant, code, re.M), f.name
            assert not re.search(parameter, code), f.name
            checked += 1
    assert checked > 50
    assert len(re.findall(r"\b12\.0\b", own)) == 1 and "roller_inertia_scale" not in yaml_text


def test_env_config_of_a_training_config():
    tree = C.to_object(
        C.compose(
            [
                "mode=PL",
                "num_envs=8",
                "seed=7",
                "board_attach=none",
                "obs=deployable",
                "env.obs_history=4",
                "scene.substeps=2",
            ]
        )
    )
    env = tree.env_config()
    assert isinstance(env, C.EnvConfig) and isinstance(env.scene, C.SceneConfig)
    assert (env.mode, env.num_envs, env.seed, env.obs, env.obs_history) == ("PL", 8, 7, "deployable", 4)
    assert env.scene.board_attach == "none" and env.scene.substeps == 2 and env.scene.contents == "all"
    assert C.TrainConfig().env_config() == C.EnvConfig()
    kw = training.env_overrides(C.compose(["num_envs=8", "seed=7"]))
    assert "mode" not in kw and "num_envs" not in kw and kw["seed"] == 7
    assert C.EnvConfig.from_dict({"mode": "PLS-R", "num_envs": 8, **kw}) == C.EnvConfig(num_envs=8, seed=7)


def test_enums_name_the_values_the_code_uses():
    """The choices are str enums whose values are what the code and configs hold (OmegaConf would match an Enum
    field by member *name*: PLS-R and 3d are no identifiers, so the fields are str checked against the values)."""
    assert C.values(C.ControlMode) == MODES and C.ControlMode.PLS_RP == "PLS-RP"
    from balance import runner, train_config

    assert set(train_config.PPO_UPDATES) == set(C.values(C.PpoUpdate))  # each update names its rsl-rl class
    assert set(runner.ALGORITHMS) == set(train_config.PPO_UPDATES.values()) | {"Distillation"}
    assert set(C.TRAIN_SCHEMAS) == set(C.values(C.Algo))
    from rsl_rl.utils import compile_model  # rsl-rl rejects the CUDA-graph modes; ours are the others

    for m in C.values(C.TorchCompileMode):
        compile_model(torch.nn.Linear(1, 1), m)
    with pytest.raises(ValueError, match="CUDA graphs"):
        compile_model(torch.nn.Linear(1, 1), "reduce-overhead")
    from balance import evaluation

    assert C.values(C.PushDir) == evaluation.PUSH_DIRS and C.values(C.Sampling) == evaluation.SAMPLINGS
    assert C.values(C.PushProtocol) == evaluation.PUSH_PROTOCOLS
    cfg = C.compose(["mode=PLS-RP", "ppo_update=sync_free"])
    assert type(cfg.mode) is str and cfg.mode == "PLS-RP" and C.to_object(cfg).ppo_update == C.PpoUpdate.SYNC_FREE
    assert C.SceneConfig(roller_shape=C.RollerShape.CYLINDER).roller_shape == "cylinder"
    assert type(C.SceneConfig(roller_shape=C.RollerShape.CYLINDER).roller_shape) is str


def test_register_is_idempotent_and_the_config_module_is_light():
    from hydra.core.config_store import ConfigStore

    C.register()
    C.register()
    repo = ConfigStore.instance().repo
    assert {"ppo_schema.yaml", "distill_schema.yaml"} <= set(repo)
    code = "import sys, balance.config; print(sorted({'warp', 'torch', 'newton'} & set(sys.modules)))"
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, cwd=ROOT, check=True)
    assert out.stdout.strip() == "[]"


# ---------------------------------------------------------------------------------------------------- overrides
#: (override, key, value): the command lines of README.md, DEVELOPERS.md, docs/, results/ and tests
DOCUMENTED = [
    ("task=balance", "task", "balance"),
    ("mode=PLS-RP", "mode", "PLS-RP"),
    ("num_envs=8", "num_envs", 8),
    ("seed=3", "seed", 3),
    ("seeds=[1,2]", "seeds", [1, 2]),
    ("seeds=[1,2,3]", "seeds", [1, 2, 3]),
    ("max_iterations=1145", "max_iterations", 1145),
    ("device=cpu", "device", "cpu"),
    ("device=cuda:0", "device", "cuda:0"),
    ("reward=reference", "reward", "reference"),
    ("reward=paper", "reward", "paper"),
    ("board_attach=none", "board_attach", "none"),
    ("schedule=fixed", "schedule", "fixed"),
    ("num_steps_per_env=8", "num_steps_per_env", 8),
    ("obs=deployable", "obs", "deployable"),
    ("env.sensor_noise=true", "env.sensor_noise", True),
    ("env.obs_latency=1", "env.obs_latency", 1),
    ("env.obs_history=8", "env.obs_history", 8),
    ("env.roller_sensor=true", "env.roller_sensor", True),
    ("env.board_imu=false", "env.board_imu", False),
    ("env.capacity_check_every=4", "env.capacity_check_every", 4),
    ("scene.njmax=512", "scene.njmax", 512),
    ("scene.roller_inertia_scale=1", "scene.roller_inertia_scale", 1.0),
    ("scene.roller_inertia_scale=12", "scene.roller_inertia_scale", 12.0),
    ("scene.roller_shape=cylinder", "scene.roller_shape", "cylinder"),
    ("scene.substeps=3", "scene.substeps", 3),
    ("scene.cone=elliptic", "scene.cone", "elliptic"),
    ("scene.solver_warnings=true", "scene.solver_warnings", True),
    ("run_dir=/tmp/cfgrun", "run_dir", "/tmp/cfgrun"),
    ("resume=runs/PLS-R/dcpu_rs", "resume", "runs/PLS-R/dcpu_rs"),
    ("console=full", "console", "full"),
    ("stop_after_s=540", "stop_after_s", 540.0),
    ("ppo_update=rsl_rl", "ppo_update", "rsl_rl"),
    ("ppo_update=sync_free", "ppo_update", "sync_free"),
    ("torch_compile_mode=default", "torch_compile_mode", "default"),
    ("save_interval=25", "save_interval", 25),
    ("init_std=0.5", "init_std", 0.5),
    ("min_std=0.05", "min_std", 0.05),
    ("entropy_coef=0.005", "entropy_coef", 0.005),
    ("learning_rate=3e-05", "learning_rate", 3e-5),
    ("mini_batch_size=32768", "mini_batch_size", 32768),
    ("num_mini_batches=4", "num_mini_batches", 4),
    ("randomize=false", "randomize", False),
    ("max_episode_length=1000", "max_episode_length", 1000),
]
TEACHER = "results/pls_r/run5_sub3_s42/model_1144.pt"
DISTILL = [
    (f"teacher={TEACHER}", "teacher", TEACHER),
    ("gradient_length=1", "gradient_length", 1),
    ("learning_rate_final=1e-4", "learning_rate_final", 1e-4),
    ("num_learning_epochs=4", "num_learning_epochs", 4),
    ("loss_type=huber", "loss_type", "huber"),
]


@pytest.mark.parametrize("override, key, value", DOCUMENTED + [("train=distill " + o, k, v) for o, k, v in DISTILL])
def test_a_documented_override_composes_to_its_value(override, key, value):
    cfg = C.compose(override.split())
    got = OmegaConf.select(cfg, key)
    assert (OmegaConf.to_container(got) if OmegaConf.is_config(got) else got) == value
    assert type(got if not OmegaConf.is_config(got) else OmegaConf.to_container(got)) is type(value)
    tree = C.to_object(cfg)
    node = tree
    for part in key.split("."):
        node = getattr(node, part)
    assert node == value


def _documented_command_lines():
    """train.py command lines (with their continuation lines; also through scripts/train_chunk.sh) in the docs."""
    files = [ROOT / "README.md", ROOT / "DEVELOPERS.md"] + [
        Path(p)
        for p in glob.glob(str(ROOT / "docs/**/*.md"), recursive=True)
        + glob.glob(str(ROOT / "results/**/*.md"), recursive=True)
    ]
    out = []
    for f in files:
        lines = f.read_text().splitlines()
        i = 0
        while i < len(lines):
            cmd = lines[i]
            while cmd.rstrip().endswith("\\") and i + 1 < len(lines):
                i += 1
                cmd = cmd.rstrip()[:-1] + " " + lines[i]
            script = re.search(r"\b(train\.py|train_chunk\.sh)\s", cmd)  # train_chunk.sh RUN_DIR STOP_S overrides
            if script:
                tail = cmd[script.end() :].split("#")[0]
                tokens = re.findall(r"(?<![\w./-])([a-z_][\w.]*=(?:\[[^\]\s]*\]|[^\s`'\"|),;]+))", tail)
                tokens = [t for t in tokens if not re.search(r"[<>$…]|=H$|=N$", t)]
                if tokens:
                    out.append((f.relative_to(ROOT).as_posix(), tokens))
            i += 1
    return out


def test_every_documented_train_command_line_composes():
    """Each train.py command line of the docs composes, and each of its key=value lands where it says."""
    from hydra.core.override_parser.overrides_parser import OverridesParser

    lines = _documented_command_lines()
    assert len(lines) >= 25
    for where, tokens in lines:
        cfg = C.compose(tokens)
        C.to_object(cfg)
        for ov in OverridesParser.create().parse_overrides(tokens):
            if ov.key_or_group in C.GROUPS:
                continue
            got, want = OmegaConf.select(cfg, ov.key_or_group), ov.value()
            assert got == want, (where, ov.key_or_group, got, want)


# ---------------------------------------------------------------------------------------------------- errors
@pytest.mark.parametrize(
    "overrides, message",
    [
        (["num_env=8"], "unknown key 'num_env'; did you mean num_envs?"),
        (["+num_env=8"], "unknown key 'num_env'; did you mean num_envs?"),
        (["++num_env=8"], "unknown key 'num_env'; did you mean num_envs?"),
        (["env.sensor_nois=true"], "unknown key 'env.sensor_nois'; did you mean env.sensor_noise?"),
        (["scene.njmx=512"], "unknown key 'scene.njmx'; did you mean scene.njmax?"),
        (["substeps=2"], "unknown key 'substeps'; did you mean scene.substeps?"),
        (
            ["env.roller_inertia_scale=1"],
            "unknown key 'env.roller_inertia_scale'; did you mean scene.roller_inertia_scale?",
        ),
        (["teacher=x"], "teacher is for train=distill only"),
        (
            ["+learning_rate_final=1e-4"],
            "learning_rate_final is for train=distill only (PPO sets its rate with schedule=adaptive | fixed)",
        ),
        (["~seed"], "~seed: settings cannot be deleted; set seed=<value>"),
        (["reward=bad"], "reward='bad' is not allowed; allowed: paper, reference"),
        (["obs=x"], "obs='x' is not allowed; allowed: paper, deployable"),
        (["board_attach=left"], "board_attach='left' is not allowed; allowed: right_foot, none"),
        (["schedule=cosine"], "schedule='cosine' is not allowed; allowed: adaptive, fixed"),
        (["console=loud"], "console='loud' is not allowed; allowed: line, full"),
        (["algo=foo"], "algo='foo' is not allowed; allowed: ppo, distill (train=ppo | train=distill)"),
        (["ppo_update=fast"], "ppo_update='fast' is not allowed; allowed: rsl_rl, sync_free, graph"),
        (
            ["torch_compile_mode=reduce-overhead"],
            "torch_compile_mode='reduce-overhead' is not allowed; allowed: null, default, max-autotune-no-cudagraphs",
        ),
        (["num_envs=0"], "num_envs=0 is not allowed; it must be an integer >= 1"),
        (["num_envs=abc"], "num_envs='abc' is not allowed; it must be an integer >= 1"),
        (["num_steps_per_env=2.5"], "num_steps_per_env=2.5 is not allowed; it must be an integer >= 1"),
        (["max_iterations=-1"], "max_iterations=-1 is not allowed; it must be an integer >= 0"),
        (["stop_after_s=soon"], "stop_after_s='soon' is not allowed; it must be a number of seconds > 0 or null"),
        (["stop_after_s=0"], "stop_after_s=0 is not allowed; it must be a number of seconds > 0 or null"),
        (["seeds=7"], "seeds=7 is not allowed; it must be a non-empty list of integers, e.g. seeds=[1,2,3]"),
        (["seeds=[]"], "seeds=[] is not allowed; it must be a non-empty list of integers, e.g. seeds=[1,2,3]"),
        (["seeds=[1,1]"], "seeds=[1, 1] is not allowed; the seeds must differ"),
        (["seed=abc"], "seed='abc' is not allowed; it must be an integer"),
        (["env.obs_history=0"], "obs_history=0 is not allowed; it must be an integer from 1 to 16"),
        (["env.obs_latency=2"], "obs_latency=2 is not allowed; allowed: 0, 1"),
        (["env.sensor_noise=maybe"], "sensor_noise='maybe' is not allowed; allowed: true, false"),
        (["env.mass_range=[1.2,1.1]"], "mass_range=[1.2, 1.1] is not allowed; it must be (lo, hi) with 0 < lo <= hi"),
        (["max_episode_length=0"], "max_episode_length=0 is not allowed; it must be >= 1"),
        (["scene.substeps=0"], "substeps=0 is not allowed; it must be an integer >= 1"),
        (["scene.roller_inertia_scale=0"], "roller_inertia_scale=0 is not allowed; it must be > 0"),
        (["scene.armature=-1"], "armature=-1 is not allowed; it must be >= 0"),
        (["scene.roller_shape=box"], "roller_shape='box' is not allowed; allowed: cylinder, capsule"),
        (["scene.solver=pgs"], "solver='pgs' is not allowed; allowed: newton, cg"),
        (["scene.robot_contacts=hands"], "robot_contacts='hands' is not allowed; allowed: all, feet"),
        (["train=distill", "loss_type=l1"], "loss_type='l1' is not allowed; allowed: mse, huber"),
        (
            ["train=distill", "learning_rate_final=0"],
            "learning_rate_final=0 is not allowed; it must be a number > 0 or null",
        ),
        (
            ["train=distill", "learning_rate_final=fast"],
            "learning_rate_final='fast' is not allowed; it must be a number > 0 or null",
        ),
        (["train=distill", "gradient_length=0"], "gradient_length=0 is not allowed; it must be an integer >= 1"),
        (
            ["mode=XX"],
            "In 'config': Could not find 'mode/XX'; Available options in 'mode': FA, FL, PA, PL, PLS-R, PLS-RP",
        ),
        (["seeds=[1,"], "no viable alternative at input '[1,'"),
    ],
)
def test_a_bad_override_is_one_line(overrides, message):
    with pytest.raises(C.ConfigError) as e:
        C.compose(overrides)
    assert str(e.value).startswith(message) and "\n" not in str(e.value)
    with pytest.raises(training.UsageError, match=re.escape(message)):  # train.py's front end
        training.compose(overrides)


def test_one_error_type_for_bad_input():
    """One error type for bad input, defined by the config: the front ends' UsageError is the config's, whose
    checks raise it as ConfigError (also a ValueError, as a bad value given to the scene or the env is), so
    ``except UsageError`` catches what the config raises."""
    from balance import cli, runs

    assert C.UsageError is runs.UsageError is training.UsageError is cli.UsageError
    assert issubclass(C.ConfigError, runs.UsageError) and issubclass(C.ConfigError, ValueError)
    assert not issubclass(runs.UsageError, ValueError)  # a bad path or checkpoint is no bad value
    with pytest.raises(runs.UsageError, match=re.escape("unknown key 'num_env'; did you mean num_envs?")):
        C.compose(["num_env=8"])
    with pytest.raises(runs.UsageError, match="substeps=0 is not allowed"):
        C.SceneConfig(substeps=0)
    with pytest.raises(runs.UsageError, match="not a training config"):
        training.env_overrides({"mode": "PLS-R"})


@pytest.mark.parametrize(
    "overrides, message",
    [
        (
            ["train=distill", "gradient_length=3"],
            "gradient_length=3 must divide num_learning_epochs x num_steps_per_env = "
            "64 (else rollout steps are never learned from)",
        ),
        (["env.seeds=[1,2]"], "env.seeds is set only by seed-batched training; pass seeds=[...] instead"),
        (["algo=distill"], "algo=distill is not allowed with train=ppo; pass train=distill"),
        (
            ["scene.robot_contacts=feet", "scene.self_collisions=true"],
            "scene.self_collisions=true is not allowed with scene.robot_contacts=feet; it needs scene.robot_contacts=all",
        ),
        (
            ["bounds_loss_coef=1e-4", "ppo_update=rsl_rl"],
            "bounds_loss_coef=0.0001 needs ppo_update=sync_free or graph and an MLP actor (got ppo_update=rsl_rl, "
            "rnn_type=None: rsl-rl's own update, which has no bounds loss)",
        ),
        (
            ["bounds_loss_coef=1e-4", "rnn_type=gru"],
            "bounds_loss_coef=0.0001 needs ppo_update=sync_free or graph and an MLP actor (got ppo_update=graph, "
            "rnn_type=gru",
        ),
        (
            ["train=distill", "bounds_loss_coef=1e-4"],
            "bounds_loss_coef is not allowed with train=distill (a PPO loss term)",
        ),
    ],
)
def test_the_cross_field_rules_run_in_to_object(overrides, message):
    cfg = C.compose(overrides)  # each value is fine on its own
    with pytest.raises(C.ConfigError, match=re.escape(message)):
        C.to_object(cfg)


def test_the_bounds_loss_reaches_the_update_only_when_on():
    """bounds_loss_coef > 0 is an argument of the sync-free / graph PPO; at 0 (the default) the algorithm config is
    the one rsl-rl's own PPO takes too, as before the setting existed."""
    from balance import train_config

    off = train_config.rslrl_config(C.to_object(C.compose([])), 4096)["algorithm"]
    on = train_config.rslrl_config(C.to_object(C.compose(["bounds_loss_coef=1e-4"])), 4096)["algorithm"]
    assert "bounds_loss_coef" not in off and on.pop("bounds_loss_coef") == 1e-4 and on == off
    with pytest.raises(C.ConfigError, match=re.escape("bounds_loss_coef=-1 is not allowed; it must be >= 0")):
        C.to_object(C.compose(["bounds_loss_coef=-1"]))


def test_unknown_key_suggestions():
    assert str(C.unknown_key("max_iteration", C.TrainConfig)) == (
        "unknown key 'max_iteration'; did you mean max_iterations?"
    )
    assert str(C.unknown_key("scene.frobnicate", C.TrainConfig)).startswith(
        "unknown key 'scene.frobnicate'; allowed: scene.roller_fixed, scene.roller_inertia_scale, "
    )
    assert str(C.unknown_key("xyzzy", C.EvalConfig)).startswith("unknown key 'xyzzy'; allowed: episodes, ")


# ---------------------------------------------------------------------------------------------------- saved runs
SAVED = sorted(glob.glob(str(ROOT / "results" / "**" / "config.yaml"), recursive=True))


def test_every_committed_run_config_loads():
    assert len(SAVED) >= 20
    for path in SAVED:
        saved = yaml.safe_load(Path(path).read_text())
        tree = C.load_run_config(saved)
        assert type(tree) is C.TRAIN_SCHEMAS[saved.get("algo", "ppo")], path
        for key, value in _flat(saved).items():  # every saved value is read back as it was
            node = tree
            for part in key.split("."):
                node = getattr(node, part)
            if dataclasses.is_dataclass(node):
                node = dataclasses.asdict(node)
            assert (list(node) if isinstance(node, tuple) else node) == value, (path, key)
        kw = training.env_overrides(saved)
        C.EnvConfig.from_dict({"mode": saved["mode"], "num_envs": 1, **kw})


def test_an_older_run_config_gets_the_settings_it_was_trained_with():
    old = C.load_run_config(yaml.safe_load((ROOT / "results/pls_r/run1_baseline/config.yaml").read_text()))
    assert old.scene.roller_shape == "cylinder" and old.scene.roller_inertia_scale == 1.0
    assert old.ppo_update == "rsl_rl" and old.torch_compile_mode is None and old.env.obs_history == 1
    assert old.scene.substeps == 4 and old.reward == "paper"
    scene = training.env_overrides(yaml.safe_load((ROOT / "results/pls_r/run1_baseline/config.yaml").read_text()))
    assert scene["scene"]["roller_shape"] == "cylinder" and scene["scene"]["roller_inertia_scale"] == 1.0
    heavy = C.load_run_config(yaml.safe_load((ROOT / "results/pls_r/variants/heavy_roller/config.yaml").read_text()))
    assert heavy.scene.roller_inertia_scale == 12.0 and heavy.scene.roller_shape == "cylinder"
    new = C.load_run_config(yaml.safe_load((ROOT / "results/repro/records/PLS-R/s1/config.yaml").read_text()))
    assert new.scene.roller_shape == "capsule" and new.ppo_update == "graph"
    d = C.load_run_config(yaml.safe_load((ROOT / "results/deployable/distill_h8_s42/config.yaml").read_text()))
    assert isinstance(d, C.DistillTrainConfig) and isinstance(d.teacher_model, C.TeacherModel)
    assert d.learning_rate_final is None and d.obs == "deployable"


def test_a_runs_record_is_its_composed_config():
    """What a run saves (config.yaml, a checkpoint's infos["config"]) is the composed config, key for key and in
    its order, and reads back as the same tree."""
    from balance import train_config

    for overrides in (
        [],
        ["train=distill", "env.mass_range=[1,2]", "learning_rate_final=1e-4"],
        ["mode=FA", "seeds=[3,1]", "scene.roller_inertia_scale=1", "stop_after_s=5"],
    ):
        cfg = C.compose(overrides)
        tree = C.to_object(cfg)
        rec = train_config.record(tree, world_size=2)
        composed = OmegaConf.to_container(cfg)
        assert rec == dict(composed, world_size=2) and list(rec) == list(composed) + ["world_size"]
        assert C.load_run_config(rec) == tree and train_config.typed(rec) == tree


def test_a_resumed_runs_overrides_are_checked_against_its_schema():
    """apply_overrides: the saved config as load_run_config reads it, the overrides checked against the run's own
    schema (a distillation takes its own keys), a group's option must be the run's, and a saved time budget is
    dropped."""
    from balance import train_config

    old = yaml.safe_load((ROOT / "results/pls_r/run1_baseline/config.yaml").read_text())
    tree = train_config.apply_overrides(
        dict(old, stop_after_s=60.0), ["max_iterations=5", "scene.substeps=2", "mode=PLS-R", "resume=elsewhere"]
    )
    assert type(tree) is C.TrainConfig and tree.max_iterations == 5 and tree.scene.substeps == 2
    assert tree.scene.roller_shape == "cylinder" and tree.ppo_update == "rsl_rl"  # what it was trained with
    assert tree.stop_after_s is None and tree.seed == old["seed"] and tree.resume == old["resume"]
    distill = yaml.safe_load((ROOT / "results/deployable/distill_h8_s42/config.yaml").read_text())
    d = train_config.apply_overrides(distill, ["train=distill", "learning_rate_final=1e-4"])
    assert type(d) is C.DistillTrainConfig and d.learning_rate_final == 1e-4 and d.teacher == distill["teacher"]
    for saved, overrides, message in [
        (old, ["num_env=8"], "unknown key 'num_env'; did you mean num_envs?"),
        (old, ["mode=FA"], "mode=FA does not match the resumed run (mode=PLS-R)"),
        (old, ["train=distill"], "train=distill does not match the resumed run (algo=ppo)"),
        (old, ["learning_rate_final=1e-4"], "learning_rate_final is for train=distill only"),
        (old, ["num_envs=0"], "num_envs=0 is not allowed; it must be an integer >= 1"),
        (old, ["~seed"], "~seed: settings cannot be deleted"),
        (distill, ["gradient_length=3"], "gradient_length=3 must divide num_learning_epochs x num_steps_per_env"),
    ]:
        with pytest.raises(C.UsageError, match=re.escape(message)):
            train_config.apply_overrides(saved, overrides)


def test_a_checkpoints_config_loads_like_the_yaml_beside_it():
    import torch

    for ckpt in sorted(glob.glob(str(ROOT / "results" / "**" / "model_*.pt"), recursive=True)):
        infos = torch.load(ckpt, map_location="cpu", weights_only=False)["infos"]
        beside = yaml.safe_load((Path(ckpt).parent / "config.yaml").read_text())
        tree = C.load_run_config(infos["config"])
        assert tree.env_config() == C.load_run_config(beside).env_config()
        env = _flat(tree.env_config().to_dict())
        for key, value in _flat(infos["env_cfg"]).items():  # the env the checkpoint was trained in
            assert (list(env[key]) if isinstance(env[key], tuple) else env[key]) == (
                list(value) if isinstance(value, tuple) else value
            ), (ckpt, key)


def test_a_saved_config_with_a_record_key_or_a_bad_setting():
    saved = OmegaConf.to_container(C.compose(["num_envs=8"]))
    assert C.load_run_config(dict(saved, world_size=2)) == C.load_run_config(saved)  # torchrun's bookkeeping
    with pytest.raises(C.ConfigError, match=re.escape("unknown key 'scene.njmx'; did you mean scene.njmax?")):
        C.load_run_config(dict(saved, scene=dict(saved["scene"], njmx=3)))
    with pytest.raises(C.ConfigError, match=re.escape("reward='x' is not allowed")):
        C.load_run_config(dict(saved, reward="x"))
    with pytest.raises(C.ConfigError, match=re.escape("algo='sac' is not allowed; allowed: ppo, distill")):
        C.load_run_config(dict(saved, algo="sac"))
    with pytest.raises(C.ConfigError, match=re.escape("not a training config: it lacks seed, reward, randomize")):
        C.load_run_config({"mode": "PLS-R", "board_attach": "none"})
    least = {k: saved[k] for k in C.REQUIRED_KEYS}  # everything else is its default
    assert C.load_run_config(least) == C.load_run_config(
        dict(least, scene={"roller_shape": "cylinder", "roller_inertia_scale": 1.0}, ppo_update="rsl_rl")
    )


# ---------------------------------------------------------------------------------------------------- key=value
def test_parse_options_reads_hydra_values_into_the_dataclass():
    o = C.parse_options(
        [
            "episodes=3",
            "num_envs=null",
            "push_dir=3d",
            "scene.friction=0.8",
            "scene.roller_shape=cylinder",
            "+seed=5",
            "episodes=4",
        ],
        C.EvalConfig,
    )
    assert isinstance(o, C.EvalConfig)
    assert (o.episodes, o.num_envs, o.push_dir, o.seed) == (4, None, "3d", 5)  # the later episodes= wins
    assert o.scene == {"friction": 0.8, "roller_shape": "cylinder"}
    assert C.parse_options([], C.EvalConfig) == C.EvalConfig()
    s = C.parse_options(["modes=[PLS-RP,FA]", "seeds=3", "evaluate=false", "out=results/x"], C.SweepConfig)
    assert (s.modes, s.seeds, s.evaluate, s.out) == (["FA", "PLS-RP"], [3], False, "results/x")
    assert C.parse_options(["modes=PLS-R"], C.SweepConfig).modes == ["PLS-R"]
    b = C.parse_options(
        ["worlds=[8,16]", "env=true", "ppo=2", "ppo_update=[graph,rsl_rl]", "scene.cone=elliptic"], C.BenchConfig
    )
    assert (b.worlds, b.ppo_update, b.scene) == ([8, 16], ["graph", "rsl_rl"], {"cone": "elliptic"})
    e = C.parse_options(["obs=deployable", "scene.substeps=2", "kp_range=[0.5,1.5]"], C.EnvConfig)
    assert e.scene.substeps == 2 and e.kp_range == (0.5, 1.5) and isinstance(e.scene, C.SceneConfig)


def test_parse_options_takes_a_fraction_for_a_float():
    o = C.parse_options(["push_duration_s=1/120", "scene.control_dt= 1 / 60"], C.EvalConfig)
    assert o.push_duration_s == 1 / 120 == C.EvalConfig().push_duration_s and o.scene == {"control_dt": 1 / 60}
    assert C.parse_options(["push_duration_s=0.008333"], C.EvalConfig).push_duration_s == 0.008333
    assert (
        C.parse_options(["push_protocol=reference", "push_duration_s=1/60"], C.Sim2SimConfig).push_duration_s == 1 / 60
    )
    assert C.parse_options(["push_increment=2.5e1/2"], C.EvalConfig).push_increment == 12.5
    assert C.parse_options(["device=1/2"], C.EvalConfig).device == "1/2"  # a string setting keeps its text
    for argv, message in (
        (["push_duration_s=1/0"], "push_duration_s='1/0' is not allowed; it must be a number"),
        (["episodes=4/2"], "episodes=4/2 is not allowed; it must be >= 0"),
        (["push_increment=-1/2"], "push_increment=-0.5 is not allowed; it must be > 0"),
    ):
        with pytest.raises(C.ConfigError, match=re.escape(message)):
            C.parse_options(argv, C.EvalConfig)


@pytest.mark.parametrize(
    "cls, argv, message",
    [
        (C.EvalConfig, ["episods=3"], "unknown key 'episods'; did you mean episodes?"),
        (C.EvalConfig, ["+episods=3"], "unknown key 'episods'; did you mean episodes?"),
        (C.EvalConfig, ["scene.frition=1"], "unknown key 'scene.frition'; did you mean scene.friction?"),
        (C.EvalConfig, ["episodes"], "unknown argument 'episodes': options are key=value"),
        (C.EvalConfig, ["~episodes"], "unknown argument '~episodes': options are key=value"),
        (C.EvalConfig, ["episodes=[1,"], "'episodes=[1,' cannot be parsed: "),
        (C.EvalConfig, ["episodes=-1"], "episodes=-1 is not allowed; it must be >= 0"),
        (C.EvalConfig, ["num_envs=0"], "num_envs=0 is not allowed; it must be >= 1"),
        (C.EvalConfig, ["push_dir=up"], "push_dir='up' is not allowed; allowed: horizontal, 3d"),
        (C.EvalConfig, ["sampling=last"], "sampling='last' is not allowed; allowed: quota, first"),
        (C.EvalConfig, ["push_duration=200"], "push_duration=200 is not allowed; it must be in 1..120"),
        (C.EvalConfig, ["push_increment=0"], "push_increment=0 is not allowed; it must be > 0"),
        (C.EvalConfig, ["progress_s=-1"], "progress_s=-1 is not allowed; it must be >= 0"),
        (C.Sim2SimConfig, ["progress_s=-5"], "progress_s=-5 is not allowed; it must be >= 0"),
        (C.EvalConfig, ["video=true", "video_frames=1"], "video_frames must be >= 2"),
        (C.EvalConfig, ["obs_latency=2"], "obs_latency=2 is not allowed; allowed: 0, 1"),
        (C.EvalConfig, ["scene.roller_shape=box"], "roller_shape='box' is not allowed; allowed: cylinder, capsule"),
        (C.EvalConfig, ["mode=XX"], "unknown control mode 'XX'; allowed: FA, FL, PA, PL, PLS-R, PLS-RP"),
        (C.EvalConfig, ["randomize=maybe"], "randomize='maybe' is not allowed; allowed: true, false"),
        (C.EvalConfig, ["push_protocol=isaac"], "push_protocol='isaac' is not allowed; allowed: ours, reference"),
        (
            C.EvalConfig,
            ["push_duration_s=0"],
            "push_duration_s=0.0 is not allowed; it must be in (0, 2] (push_interval x the control step)",
        ),
        (
            C.EvalConfig,
            ["push_interval=2", "push_duration_s=1/20"],
            "push_duration_s=0.05 is not allowed; it must be in (0, 0.0333333]",
        ),
        (C.Sim2SimConfig, ["episods=3"], "unknown key 'episods'; did you mean episodes?"),
        (C.Sim2SimConfig, ["tolerance_max_steps=0"], "tolerance_max_steps=0 is not allowed; it must be >= 1"),
        (C.Sim2SimConfig, ["effort_limit=both"], "effort_limit='both' is not allowed; allowed: joint, actuator"),
        (C.Sim2SimConfig, ["push_duration=3", "push_interval=2"], "push_duration=3 is not allowed; it must be in 1..2"),
        (C.SweepConfig, ["modes=[FOO]"], "mode 'FOO' is not allowed; allowed: FA, FL, PA, PL, PLS-R, PLS-RP"),
        (C.SweepConfig, ["modes=[FA,FA]"], "modes=[FA,FA] is not allowed; the modes must differ"),
        (C.SweepConfig, ["seeds=[1,1]"], "seeds=[1, 1] is not allowed; the seeds must differ"),
        (C.SweepConfig, ["seeds=[a]"], "seeds=['a'] is not allowed; it must be a non-empty list of integers"),
        (C.SweepConfig, ["evaluate=maybe"], "evaluate=maybe is not allowed; allowed: true, false"),
        (C.SweepConfig, ["stop_after_s=0"], "stop_after_s=0 is not allowed; it must be a number of seconds > 0"),
        (C.SweepConfig, ["threshold=x"], "threshold=x is not allowed; it must be a number"),
        (C.SweepConfig, ["out="], "out= needs a folder"),
        (C.BenchConfig, ["ppo_update=[graph]"], "ppo_compile and ppo_update need ppo=<iterations>"),
        (C.BenchConfig, ["ppo=2"], "ppo and profile need env=true"),
        (C.BenchConfig, ["env=true", "profile=8"], "profile=8 must be one of worlds=[1024,4096,16384]"),
        (
            C.BenchConfig,
            ["ppo_compile=reduce-overhead"],
            "ppo_compile='reduce-overhead' is not allowed; allowed: null, default, max-autotune-no-cudagraphs",
        ),
        (C.BenchConfig, ["scene.warp_speed=1"], "unknown key 'scene.warp_speed'; allowed: scene.roller_fixed, "),
        (C.BenchConfig, ["worlds=[]"], "worlds=[] is not allowed; it must be a non-empty list of integers >= 1"),
        (C.BenchConfig, ["scene.substeps=2"], "scene.substeps is not a bench setting; use substeps=[...]"),
    ],
)
def test_parse_options_errors_are_one_line(cls, argv, message):
    with pytest.raises(C.ConfigError) as e:
        C.parse_options(argv, cls)
    assert str(e.value).startswith(message) and "\n" not in str(e.value)


def test_help_text_lists_every_option_with_its_default_and_help():
    text = C.help_text(C.EvalConfig)
    lines = text.splitlines()
    for f in dataclasses.fields(C.EvalConfig):
        assert any(
            ln.split()[0].startswith(f"{f.name}=") or ln.split()[0].startswith(f"{f.name}.<key>")
            for ln in lines
            if ln.strip()
        ), f.name
    assert re.search(r"^  episodes=2048 +validation episodes \(0: skip\)$", text, re.M)
    assert re.search(r"^  scene\.<key>=<value> +physics other than the run's", text, re.M)
    train = C.help_text(C.TrainConfig)
    assert re.search(r"^  scene\.roller_inertia_scale=12\.0 +x the true solid-cylinder inertia", train, re.M)
    assert re.search(r"^  seeds=null +e\.g\. \[1,2,3\]", train, re.M) and "  hidden_dims=[256,128,64]" in train
    assert all(
        f.metadata.get("help")
        for cls in (
            C.TrainConfig,
            C.DistillTrainConfig,
            C.EvalConfig,
            C.Sim2SimConfig,
            C.SweepConfig,
            C.BenchConfig,
            C.EnvConfig,
            C.SceneConfig,
        )
        for f in dataclasses.fields(cls)
    )


# ---------------------------------------------------------------------------------------------------- the front ends
def test_the_front_ends_take_their_options_from_the_tree(monkeypatch):
    """play.py's options are EvalConfig; sim2sim's hold EvalConfig's settings (default, help, check) but for their
    own episode counts; the bench runs what parse_options makes of its command line."""
    from balance import bench, player, sim2sim

    assert player.PlayConfig is C.EvalConfig and sim2sim.Sim2SimConfig is C.Sim2SimConfig
    shared = [f for f in dataclasses.fields(C.Sim2SimConfig) if f.name in C.EvalConfig.__dataclass_fields__]
    assert len(shared) == 20
    for f in shared:
        e = C.EvalConfig.__dataclass_fields__[f.name]
        assert f.metadata.get("check") is e.metadata.get("check"), f.name
        assert (f.default == e.default) == (f.name not in ("episodes", "tolerance_episodes")), f.name
    assert (C.Sim2SimConfig().episodes, C.Sim2SimConfig().tolerance_episodes) == (100, 20)
    seen = []
    monkeypatch.setattr(bench, "run", seen.append)
    assert bench.main(["worlds=[8,16]", "env=true", "ppo=2", "scene.cone=elliptic"]) == 0
    assert seen == [C.BenchConfig(worlds=[8, 16], env=True, ppo=2, scene={"cone": "elliptic"})]


def test_the_sweeps_defaults_are_written_once():
    from balance import sweep

    args = sweep.Args()
    for f in dataclasses.fields(C.SweepConfig):
        want = getattr(args, f.name)
        assert (str(want) if isinstance(want, Path) else want) == getattr(C.SweepConfig(), f.name), f.name
    assert set(sweep.SWEEP_KEYS) == {f.name for f in dataclasses.fields(C.SweepConfig)}
    assert (sweep.DEFAULT_OUT, sweep.THRESHOLD) == (C.SweepConfig().out, C.SweepConfig().threshold)
    assert (sweep.DEFAULT_RUNS, sweep.DEFAULT_SEEDS) == ("runs/sweep", [1, 2, 3, 4, 5])
    code = "\n".join(p.read_text() for p in (ROOT / "balance" / "sweep").glob("*.py"))
    for value in (r"['\"]results/repro['\"]", r"['\"]runs/sweep['\"]", r"800\.0", r"\[1, 2, 3, 4, 5\]"):
        assert not re.search(rf"^\s*\w+\s*(:[^=\n]+)?=\s*{value}", code, re.M), value


def test_train_script_refuses_an_unknown_key_after_hydras_flags_too(tmp_path):
    """``-m`` (or any flag) hands the command line to Hydra without the up-front compose; ``+num_env=8`` is still
    no setting."""
    r = subprocess.run(
        [sys.executable, str(ROOT / "train.py"), "-m", "+num_env=8", "device=cpu"],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2 and r.stderr.strip().splitlines()[-1] == (
        "error: unknown key 'num_env'; did you mean num_envs?"
    )
    assert "Traceback" not in r.stderr and not list(tmp_path.rglob("config.yaml"))  # no run was started
