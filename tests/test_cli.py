"""Every command-line front end takes ``key=value`` options of one dataclass of the config tree: ``--help`` lists
each option with its default, an unknown key is one did-you-mean line (exit 2, no traceback, nothing written), and
every command line of these front ends that the docs show parses."""

import dataclasses
import glob
import os
import re
import shlex
import subprocess
import sys
from pathlib import Path

import pytest

from balance import bench, config, curves, mjcf, physics_study, player, sim2sim, sweep
from balance.cli import UsageError

ROOT = Path(__file__).resolve().parents[1]

#: name -> (main, its options, the command, arguments with an unknown key, the did-you-mean line, files it would
#: write); ``{tmp}`` is the test's folder
FRONT_ENDS = {
    "play": (
        player.main,
        config.EvalConfig,
        [str(ROOT / "play.py")],
        ["{tmp}/model_1.pt", "episods=3", "out_dir={tmp}/eval"],
        "unknown key 'episods'; did you mean episodes?",
        ["eval/eval.json"],
    ),
    "sim2sim": (
        sim2sim.main,
        config.Sim2SimConfig,
        ["-m", "balance.sim2sim"],
        ["{tmp}", "tolerance_episdes=1", "out_dir={tmp}/s"],
        "unknown key 'tolerance_episdes'; did you mean tolerance_episodes?",
        ["s/sim2sim.json"],
    ),
    "sweep": (
        sweep.main,
        config.SweepConfig,
        ["-m", "balance.sweep"],
        ["eval.episods=3", "out={tmp}/out"],
        "unknown key 'eval.episods'; did you mean eval.episodes?",
        ["out"],
    ),
    "bench": (
        bench.main,
        config.BenchConfig,
        ["-m", "balance.bench"],
        ["worlds=[2]", "wramup=1", "device=cpu", "json={tmp}/b.json", "md={tmp}/b.md"],
        "unknown key 'wramup'; did you mean warmup?",
        ["b.json", "b.md"],
    ),
    "curves": (
        curves.main,
        curves.CurvesConfig,
        ["-m", "balance.curves"],
        ["{tmp}", "out={tmp}/c.png", "lables=[a]"],
        "unknown key 'lables'; did you mean labels?",
        ["c.png"],
    ),
    "physics_study": (
        physics_study.main,
        physics_study.PhysicsStudyConfig,
        ["-m", "balance.physics_study"],
        ["substep=[3]"],
        "unknown key 'substep'; did you mean substeps?",
        [],
    ),
    "mjcf": (
        mjcf.main,
        mjcf.MjcfCommand,
        ["-m", "balance.mjcf"],
        ["board_atach=none", "out={tmp}/scene.xml"],
        "unknown key 'board_atach'; did you mean board_attach?",
        ["scene.xml"],
    ),
}


def _default(f):
    return f.default_factory() if f.default_factory is not dataclasses.MISSING else f.default


@pytest.mark.parametrize("name", FRONT_ENDS)
def test_help_lists_every_option_with_its_default(name, capsys):
    main, options, *_ = FRONT_ENDS[name]
    assert main(["--help"]) == 0
    out = capsys.readouterr().out
    assert out.startswith("usage: python ")
    rows = out.split("\noptions (key=value, shown with the default):\n", 1)[1].splitlines()
    assert len(rows) == len(dataclasses.fields(options))
    for f, row in zip(dataclasses.fields(options), rows):
        default = _default(f)
        if isinstance(default, dict):
            key = f"{f.name}.<key>=<value>"
        else:
            key = f"{f.name}={'???' if default is dataclasses.MISSING else config.render(default)}"
        assert re.fullmatch(rf"  {re.escape(key)} +{re.escape(f.metadata['help'])}", row), (row, key)


@pytest.mark.parametrize("name", FRONT_ENDS)
def test_an_unknown_key_is_one_did_you_mean_line(name, tmp_path):
    _, _, command, argv, message, files = FRONT_ENDS[name]
    env = dict(
        os.environ, PYTHONPATH=str(ROOT), WARP_CACHE_PATH=os.environ.get("WARP_CACHE_PATH", str(ROOT / ".warpcache"))
    )
    r = subprocess.run(
        [sys.executable, *command, *(a.format(tmp=tmp_path) for a in argv)],
        cwd=tmp_path,
        env=env,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert r.returncode == 2, r.stderr[-2000:]
    assert r.stderr.splitlines() == [f"error: {message}"] and r.stdout == ""
    assert not [f for f in files if (tmp_path / f).exists()] and not list(tmp_path.iterdir())


# ---------------------------------------------------------------------------------------------------- the docs
def _documented_command_lines() -> list[tuple[str, str, list[str]]]:
    """(file, module, arguments) of every ``python -m balance.{bench,curves,physics_study,mjcf,sim2sim}`` command in
    README.md, DEVELOPERS.md, docs/**/*.md, results/**/*.md and results/*.sh (continuation lines joined, ``$B``
    expanded as the script defines it, ``$DEST``, ``$n`` and ``N`` filled in)."""
    files = [ROOT / "README.md", ROOT / "DEVELOPERS.md"] + [
        Path(p)
        for p in sorted(
            glob.glob(str(ROOT / "docs/**/*.md"), recursive=True)
            + glob.glob(str(ROOT / "results/**/*.md"), recursive=True)
            + glob.glob(str(ROOT / "results/*.sh"))
        )
    ]
    out = []
    for f in files:
        text = re.sub(r"\\\n", " ", f.read_text())  # continuation lines (in a double-quoted word too)
        b = re.search(r'^B="(python -m balance\.\w+[^"]*)"', text, re.M)
        for line in text.splitlines():
            if b is not None:
                line = re.sub(r"^(\s*)\$B\b", lambda m, b=b: m[1] + b[1], line)
            for m in re.finditer(r"python -m balance\.(bench|curves|physics_study|mjcf|sim2sim)\b([^`\n]*)", line):
                if m.start() > 0 and line[m.start() - 1] == '"':
                    continue  # the definition of $B
                tail = re.split(r"\s(?:2>&1|\||#|>)", m[2])[0].replace("$DEST", "/tmp/out").replace("$n", "3")
                tail = tail.replace("[N]", "[3]")
                out.append((f.relative_to(ROOT).as_posix(), m[1], shlex.split(tail)))
    return out


def test_every_documented_command_line_parses():
    lines = _documented_command_lines()
    modules = {m for _, m, _ in lines}
    assert {"bench", "curves", "physics_study", "mjcf"} <= modules and len(lines) >= 15
    parse = {
        "bench": lambda a: config.parse_options(a, config.BenchConfig),
        "curves": curves.parse_args,
        "physics_study": lambda a: config.parse_options(a, physics_study.PhysicsStudyConfig),
        "mjcf": lambda a: config.parse_options(a, mjcf.MjcfCommand),
        "sim2sim": sim2sim.parse_args,
    }
    checked = 0
    for where, module, argv in lines:
        if any(re.search(r"[<>]", a) for a in argv) or (module == "sim2sim" and not argv):
            continue  # a placeholder (<checkpoint>), or the command named in the text
        try:
            parse[module](argv)
        except (config.ConfigError, UsageError) as e:
            pytest.fail(f"{where}: python -m balance.{module} {' '.join(argv)}: {e}")
        checked += 1
    assert checked >= 15
