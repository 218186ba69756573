"""The benchmark script runs end to end on the CPU and writes its table (numbers are not asserted here)."""

import json

import pytest

from balance import bench
from balance.scene import SceneConfig


def test_bench_writes_table(tmp_path, capsys):
    out_json, out_md = tmp_path / "b.json", tmp_path / "b.md"
    assert bench.main(["--worlds", "2", "--substeps", "2", "--env", "--ppo", "1", "--profile", "2", "--steps", "3",
                       "--warmup", "1", "--device", "cpu", "--json", str(out_json), "--md", str(out_md)]) == 0
    rows = json.loads(out_json.read_text())
    # train.py's default update, ppo_update=graph, is the sync-free update off CUDA, and its rows say so
    assert [r["kind"] for r in rows] == ["physics", "env (PLS-R)", "ppo (CUDA-graph update: sync-free off CUDA)",
                                         "ppo (rsl-rl logger) (CUDA-graph update: sync-free off CUDA)"]
    assert all(r["steps_per_s"] > 0 and "error" not in r for r in rows)
    ppo = rows[2]
    assert ppo["collect_s"] > 0 and ppo["learn_s"] > 0 and ppo["iteration_s"] >= ppo["collect_s"]
    prof = rows[-1]["profile"]
    assert set(prof) == {"inference", "env_step", "storage", "logger", "returns", "update", "log", "total"}
    assert all(v > 0 for v in prof.values()) and prof["env_step"] > prof["returns"]
    md = out_md.read_text()
    assert "| physics | 2 | 2 |" in md and "| ppo (CUDA-graph update: sync-free off CUDA) | 2 | 2 |" in md
    assert "| env_step |" in md


def test_bench_rejects_bad_options(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--worlds", "2", "--ppo", "1"])  # --ppo without --env
    assert "--ppo and --profile need --env" in capsys.readouterr().err
    with pytest.raises(SystemExit):
        bench.main(["--worlds", "2", "--env", "--profile", "3"])
    assert "must be one of --worlds" in capsys.readouterr().err


def test_bench_scene_settings(tmp_path, capsys):
    out_json = tmp_path / "b.json"
    assert bench.main(["--worlds", "2", "--steps", "2", "--warmup", "1", "--device", "cpu",
                       "--scene", "iterations=5", "cone=elliptic", "--json", str(out_json)]) == 0
    rows = json.loads(out_json.read_text())
    assert rows[0]["scene"] == {"iterations": 5, "cone": "elliptic"} and rows[0]["steps_per_s"] > 0
    assert [r["substeps"] for r in rows] == [SceneConfig.substeps]  # no --substeps: the scene's default
    assert "Scene settings: iterations=5 cone=elliptic" in capsys.readouterr().out
    with pytest.raises(SystemExit):
        bench.main(["--worlds", "2", "--scene", "warp_speed=9"])
    assert "unknown scene setting(s) warp_speed" in capsys.readouterr().err


def test_bench_ppo_compiled_row(tmp_path):
    """--ppo-compile adds a PPO row with torch.compile'd actor and critic (compiled in the warm-up)."""
    out_json = tmp_path / "b.json"
    assert bench.main(["--worlds", "2", "--substeps", "2", "--env", "--ppo", "1", "--ppo-compile", "default",
                       "--ppo-update", "rsl_rl", "sync_free", "graph", "--steps", "2", "--warmup", "1", "--device",
                       "cpu", "--json", str(out_json)]) == 0
    rows = json.loads(out_json.read_text())
    assert [r["kind"] for r in rows][-4:] == ["ppo (torch.compile default) (CUDA-graph update: sync-free off CUDA)",
                                             "ppo (rsl-rl update)", "ppo (sync-free update)",
                                             "ppo (CUDA-graph update: sync-free off CUDA)"]
    assert all(r["steps_per_s"] > 0 and "error" not in r for r in rows[-4:])


def test_kernel_timing_aggregate_against_hand_sums():
    """The per-kernel table: launches and milliseconds summed per kernel name, shares of the total, largest first."""
    import numpy as np
    from types import SimpleNamespace as R

    rng = np.random.default_rng(3)
    names = rng.choice(["solve", "collide", "fk", "obs"], size=200)
    ms = rng.uniform(0.001, 0.5, size=200)
    rows = bench.aggregate_timing([R(name=n, elapsed=e) for n, e in zip(names, ms)])
    ref = {n: (int((names == n).sum()), float(ms[names == n].sum())) for n in set(names)}
    assert {r["name"]: (r["calls"], round(r["ms"], 9)) for r in rows} == {k: (c, round(m, 9)) for k, (c, m) in ref.items()}
    assert [r["ms"] for r in rows] == sorted((r["ms"] for r in rows), reverse=True)
    np.testing.assert_allclose(sum(r["share"] for r in rows), 1.0)
    np.testing.assert_allclose(rows[0]["share"], rows[0]["ms"] / ms.sum())
    assert bench.aggregate_timing([]) == []
    lines = bench.kernel_table(dict(worlds=8, substeps=4, ms_per_step=ms.sum(), kernels=rows), "gpu", top=2)
    assert lines[-1].startswith("| (2 others) |") and f"| {rows[0]['name']} |" in lines[5]


def test_bench_kernels_needs_cuda(capsys):
    with pytest.raises(SystemExit):
        bench.main(["--worlds", "2", "--kernels", "3", "--device", "cpu"])
    assert "--kernels needs a CUDA device" in capsys.readouterr().err
