"""The benchmark script runs end to end on the CPU and writes its table (numbers are not asserted here); its options
are key=value (balance.config.BenchConfig), bad ones one error line."""

import json

import pytest

from balance import bench
from balance.scene import SceneConfig


def test_bench_writes_table(tmp_path, capsys):
    out_json, out_md = tmp_path / "b.json", tmp_path / "b.md"
    assert (
        bench.main(
            [
                "worlds=[2]",
                "substeps=[2]",
                "env=true",
                "ppo=1",
                "profile=2",
                "steps=3",
                "warmup=1",
                "device=cpu",
                f"json={out_json}",
                f"md={out_md}",
            ]
        )
        == 0
    )
    rows = json.loads(out_json.read_text())
    # train.py's default update, ppo_update=graph, is the sync-free update off CUDA, and its rows say so
    assert [r["kind"] for r in rows] == [
        "physics",
        "env (PLS-R)",
        "ppo (CUDA-graph update: sync-free off CUDA)",
        "ppo (rsl-rl logger) (CUDA-graph update: sync-free off CUDA)",
    ]
    assert all(r["steps_per_s"] > 0 and "error" not in r for r in rows)
    ppo = rows[2]
    assert ppo["collect_s"] > 0 and ppo["learn_s"] > 0 and ppo["iteration_s"] >= ppo["collect_s"]
    prof = rows[-1]["profile"]
    assert set(prof) == {"inference", "env_step", "storage", "logger", "returns", "update", "log", "total"}
    assert all(v > 0 for v in prof.values()) and prof["env_step"] > prof["returns"]
    md = out_md.read_text()
    assert "| physics | 2 | 2 |" in md and "| ppo (CUDA-graph update: sync-free off CUDA) | 2 | 2 |" in md
    assert "| env_step |" in md


@pytest.mark.parametrize(
    "argv, message",
    [
        (["worlds=[2]", "ppo=1"], "ppo and profile need env=true"),  # ppo without env
        (["worlds=[2]", "env=true", "profile=3"], "profile=3 must be one of worlds=[2]"),
        (["worlds=[2]", "scene.warp_speed=9"], "unknown key 'scene.warp_speed'; allowed: scene.roller_fixed, "),
        (["worlds=[2]", "scene.substeps=2"], "scene.substeps is not a bench setting; use substeps=[...]"),
        (["--worlds", "2"], "unknown argument '--worlds': options are key=value"),
    ],
)
def test_bench_rejects_bad_options(argv, message, tmp_path, capsys):
    assert bench.main(argv + [f"json={tmp_path / 'b.json'}"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert len(err) == 1 and err[0].startswith(f"error: {message}"), err
    assert not (tmp_path / "b.json").exists()


def test_bench_scene_settings(tmp_path, capsys):
    out_json = tmp_path / "b.json"
    assert (
        bench.main(
            [
                "worlds=[2]",
                "steps=2",
                "warmup=1",
                "device=cpu",
                "scene.iterations=5",
                "scene.cone=elliptic",
                f"json={out_json}",
            ]
        )
        == 0
    )
    rows = json.loads(out_json.read_text())
    assert rows[0]["scene"] == {"iterations": 5, "cone": "elliptic"} and rows[0]["steps_per_s"] > 0
    assert [r["substeps"] for r in rows] == [SceneConfig.substeps]  # no substeps=: the scene's default
    assert "Scene settings: iterations=5 cone=elliptic" in capsys.readouterr().out


def test_bench_ppo_compiled_row(tmp_path):
    """ppo_compile= adds a PPO row with torch.compile'd actor and critic (compiled in the warm-up)."""
    out_json = tmp_path / "b.json"
    assert (
        bench.main(
            [
                "worlds=[2]",
                "substeps=[2]",
                "env=true",
                "ppo=1",
                "ppo_compile=default",
                "ppo_update=[rsl_rl,sync_free,graph]",
                "steps=2",
                "warmup=1",
                "device=cpu",
                f"json={out_json}",
            ]
        )
        == 0
    )
    rows = json.loads(out_json.read_text())
    assert [r["kind"] for r in rows][-4:] == [
        "ppo (torch.compile default) (CUDA-graph update: sync-free off CUDA)",
        "ppo (rsl-rl update)",
        "ppo (sync-free update)",
        "ppo (CUDA-graph update: sync-free off CUDA)",
    ]
    assert all(r["steps_per_s"] > 0 and "error" not in r for r in rows[-4:])


def test_kernel_timing_aggregate_against_hand_sums():
    """The per-kernel table: launches and milliseconds summed per kernel name, shares of the total, largest first."""
    from types import SimpleNamespace as R

    import numpy as np

    rng = np.random.default_rng(3)
    names = rng.choice(["solve", "collide", "fk", "obs"], size=200)
    ms = rng.uniform(0.001, 0.5, size=200)
    rows = bench.aggregate_timing([R(name=n, elapsed=e) for n, e in zip(names, ms)])
    ref = {n: (int((names == n).sum()), float(ms[names == n].sum())) for n in set(names)}
    assert {r["name"]: (r["calls"], round(r["ms"], 9)) for r in rows} == {
        k: (c, round(m, 9)) for k, (c, m) in ref.items()
    }
    assert [r["ms"] for r in rows] == sorted((r["ms"] for r in rows), reverse=True)
    np.testing.assert_allclose(sum(r["share"] for r in rows), 1.0)
    np.testing.assert_allclose(rows[0]["share"], rows[0]["ms"] / ms.sum())
    assert bench.aggregate_timing([]) == []
    lines = bench.kernel_table(dict(worlds=8, substeps=4, ms_per_step=ms.sum(), kernels=rows), "gpu", top=2)
    assert lines[-1].startswith("| (2 others) |") and f"| {rows[0]['name']} |" in lines[5]


def test_bench_kernels_needs_cuda(capsys):
    assert bench.main(["worlds=[2]", "kernels=3", "device=cpu"]) == 2
    err = capsys.readouterr().err.splitlines()
    assert err == ["error: kernels= needs a CUDA device (Warp's CUDA activity timing), got 'cpu'"]
