"""The job helpers in scripts/ on the CPU: a run trained in chunks to its end, its evaluation into a given folder,
and their usage lines."""

import os
import subprocess
import sys
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]
TINY = [
    "mode=PLS-RP",
    "num_envs=4",
    "num_steps_per_env=8",
    "max_iterations=3",
    "save_interval=1",
    "seed=3",
    "device=cpu",
]


def _bash(*args, cwd):
    env = dict(os.environ, PYTHON=sys.executable, PYTHONPATH=f"{ROOT}{os.pathsep}{os.environ.get('PYTHONPATH', '')}")
    return subprocess.run(["bash", *map(str, args)], cwd=cwd, env=env, capture_output=True, text=True, timeout=900)


@pytest.fixture(scope="module")
def chunked(tmp_path_factory):
    """A run trained by train_chunk.sh in two calls: the first stops after 1 s (the iteration that passes it saves a
    checkpoint), the second, with a relative run folder from another working directory, finishes it."""
    base = tmp_path_factory.mktemp("chunks")
    first = _bash(ROOT / "scripts" / "train_chunk.sh", "run", 1, *TINY, cwd=base)
    second = _bash(ROOT / "scripts" / "train_chunk.sh", "run", 600, cwd=base)
    return base, first, second


def test_train_chunk_resumes_until_the_run_is_finished(chunked):
    base, first, second = chunked
    assert first.returncode == 0, first.stderr[-2000:]
    assert "not finished: iteration" in first.stdout and "run this command again" in first.stdout
    assert second.returncode == 0, second.stderr[-2000:]
    assert f"finished: {base / 'run' / 'model_2.pt'}" in second.stdout
    log = (base / "run" / "train_chunks.log").read_text()
    assert "run_dir=" in log and f"resume={base / 'run'}" in log  # started there, then resumed from its folder
    rows = (base / "run" / "metrics.csv").read_text().splitlines()
    assert [r.split(",")[0] for r in rows[1:]] == ["0", "1", "2"]  # one unbroken line of training


def test_evaluate_writes_into_the_folder_it_is_given(chunked, tmp_path):
    base, _, _ = chunked
    r = _bash(
        ROOT / "scripts" / "evaluate.sh",
        base / "run",
        tmp_path / "ev",
        "episodes=2",
        "tolerance_episodes=1",
        "num_envs=2",
        "device=cpu",
        "compare_protocols=false",
        cwd=tmp_path,
    )
    assert r.returncode == 0, r.stderr[-2000:]
    assert (tmp_path / "ev" / "eval.json").is_file() and (tmp_path / "ev" / "exported" / "policy.onnx").is_file()
    log = (tmp_path / "ev" / "play.log").read_text()
    assert log.startswith("# card: ") and "| PLS-RP |" in log


def test_build_cuda_kernels_fills_a_warp_cache_with_sm90_builds(tmp_path, capsys):
    """On this CPU host (NVRTC, no GPU): the kernels of balance.kernels, defined by the short CPU pass, built as sm_90
    PTX and CUBIN into OUT/<warp version>/<module identifier>/, the folders Warp looks in on a GPU node; only the
    modules asked for. (That a GPU node then loads them instead of compiling is a check for a GPU machine.)
    ``scripts/build_cuda_kernels.sh`` is this command with its output folder and a log."""
    import warp as wp

    from balance import precompile

    assert precompile.main([f"out={tmp_path / 'wc'}", "arch=[90]", "only=balance.kernels.re"]) == 0  # reset, rewards
    built = sorted(p.name for p in (tmp_path / "wc" / wp.config.version).iterdir())
    assert [n.rsplit("_", 1)[0] for n in built] == ["wp_balance.kernels.reset", "wp_balance.kernels.rewards"], built
    for name in built:
        files = sorted(f.name for f in (tmp_path / "wc" / wp.config.version / name).iterdir())
        assert f"{name}.sm90.ptx" in files and f"{name}.sm90.cubin" in files and f"{name}.meta" in files, files
    assert "done: 4 artifacts of 2 modules" in capsys.readouterr().out


def test_precompile_bad_input_is_one_error_line(tmp_path):
    from balance import precompile

    assert precompile.main(["arch=[90]"]) == 2
    assert precompile.main([f"out={tmp_path}", "arch=[]"]) == 2


@pytest.mark.parametrize("script", ["train_chunk.sh", "evaluate.sh", "bench.sh", "build_cuda_kernels.sh"])
def test_scripts_say_how_to_call_them(script, tmp_path):
    r = _bash(ROOT / "scripts" / script, cwd=tmp_path)
    assert r.returncode == 2 and r.stderr.startswith(f"usage: bash scripts/{script} ")
