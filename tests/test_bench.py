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
        (["variants=['substeps=2']"], "variants entry 'substeps=2': substeps is not a variant setting"),
        (["variants=['iterations=0']"], "variants entry 'iterations=0': iterations=0 is not allowed"),
        (["variants=['warp_speed=9']"], "variants entry 'warp_speed=9': unknown scene setting(s) warp_speed; allowed:"),
        (["variants=['iterations']"], "variants entry 'iterations': 'iterations' is not key=value"),
        (["variants=[3]"], "variants=[3] is not allowed; it must be a list of quoted scene settings"),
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


def test_bench_variants_each_get_their_rows(tmp_path, capsys):
    """variants= benchmarks each set of scene settings over scene.* in the same run, labelled, the baseline first;
    a variant the scene refuses is a row with its error, and the next variant still runs."""
    out_json, out_md = tmp_path / "b.json", tmp_path / "b.md"
    argv = [
        "worlds=[2]",
        "steps=2",
        "warmup=1",
        "device=cpu",
        "scene.cone=elliptic",
        f"json={out_json}",
        f"md={out_md}",
    ]
    last = "iterations=5 ls_iterations=4 control_dt=1/60"  # a fraction for a float setting, as scene.<key>= takes
    assert bench.main(argv + [f"variants=['robot_contacts=feet','nconmax=2','{last}']"]) == 0
    rows = json.loads(out_json.read_text())
    assert [r["variant"] for r in rows] == ["baseline", "robot_contacts=feet", "nconmax=2", last]
    assert [r["scene"] for r in rows] == [
        {"cone": "elliptic"},
        {"cone": "elliptic", "robot_contacts": "feet"},
        {"cone": "elliptic", "nconmax": 2},
        {"cone": "elliptic", "iterations": 5, "ls_iterations": 4, "control_dt": 1 / 60},
    ]
    assert "error" in rows[2] and "scene.nconmax>=" in rows[2]["error"]  # the variant reached the scene
    assert all(r["steps_per_s"] > 0 and "error" not in r for r in rows[:2] + rows[3:])
    md = out_md.read_text()
    assert "| device | variant | kind |" in md and "| robot_contacts=feet | physics | 2 |" in md
    assert f"| {last} | physics | 2 |" in md
    assert f"| kind | worlds | substeps | baseline | robot_contacts=feet | nconmax=2 | {last} |" in md


def test_variant_tables_compare_each_variant_with_the_baseline():
    """The summary of a variants= run: each row's steps/s and its change against the baseline's row of the same
    kind, worlds and substeps (an error row says so); each kernel profile's ms per family side by side."""

    def row(v, kind, n, sps, **kw):
        return dict(variant=v, kind=kind, worlds=n, substeps=3, steps_per_s=sps, **kw)

    def prof(v, total, fams):
        families = [dict(family=f, ms=ms) for f, ms in fams.items()]
        return dict(variant=v, kind="kernel profile", worlds=64, substeps=3, ms_per_step=total, families=families)

    rows = [
        row("baseline", "physics", 64, 1000.0),
        row("baseline", "env (PLS-R)", 64, 800.0),
        prof("baseline", 10.0, {"solver": 6.0, "smooth": 4.0}),
        row("a=1", "physics", 64, 1250.0),
        row("a=1", "env (PLS-R)", 64, float("nan"), error="CapacityError: ..."),
        prof("a=1", 7.0, {"smooth": 5.0, "solver": 1.5, "narrow": 0.5}),
        row("b=2", "physics", 64, 900.0),
    ]
    text = "\n".join(bench.variant_tables(rows))
    assert "| kind | worlds | substeps | baseline | a=1 | b=2 |" in text
    assert "| physics | 64 | 3 | 1,000 | 1,250 (+25.0 %) | 900 (-10.0 %) |" in text
    assert "| env (PLS-R) | 64 | 3 | 800 | error | – |" in text
    assert "| family | baseline | a=1 |" in text
    lines = text.splitlines()
    fam = lines[lines.index("| family | baseline | a=1 |") + 2 :]
    assert fam == [
        "| solver | 6.000 | 1.500 |",
        "| smooth | 4.000 | 5.000 |",
        "| narrow | 0.000 | 0.500 |",
        "| total | 10.00 | 7.00 |",
    ]
    assert "family" not in "\n".join(bench.variant_tables(rows[:2]))  # no kernel profile: no family table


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


def test_kernel_families_of_the_scene_kernels():
    """Every kernel the scene loads gets the family of the module that defines it (the solver's split into its line
    search and the rest), found by the name CUDA timing reports, with or without its hash; the family table sums
    the kernel rows as a numpy reference does."""
    import numpy as np
    from mujoco_warp._src import constraint, forward, smooth, solver

    from balance import scene as scene_module

    scene = bench._held_scene(2, 1, "cpu")
    scene.step()
    fam = bench.kernel_families()
    expect = {
        solver._linesearch_zero_jv: "solver: line search",
        solver._inertia_scale: "solver: iterations (gradient, Hessian)",
        constraint._zero_constraint_counts: "constraint assembly",
        smooth._kinematics_branch: "kinematics and dynamics (smooth)",
        forward._next_velocity: "actuation and integration (forward)",
        scene_module._apply_push: "ours: the env's kernels, pushes, overflow flags",
    }
    for kernel, family in expect.items():
        assert bench.family_of(f"forward kernel {kernel.get_mangled_name()}", fam) == family, kernel.key
        assert bench.family_of(f"forward kernel {kernel.key}_0123abcdef", fam) == family, kernel.key
    assert bench.family_of("forward kernel no_such_kernel_0123abcdef", fam) == "other"
    assert bench.module_family("mujoco_warp._src.collision_driver", "_nxn_broadphase") == "collision: broad phase"
    assert bench.module_family("mujoco_warp._src.collision_primitive", "k") == "collision: narrow phase"
    assert bench.module_family("mujoco_warp._src.passive", "k") == "passive forces (gravity, springs, damping)"
    assert bench.module_family("mujoco_warp._src.support", "k") == "MuJoCo Warp, other"
    assert bench.module_family("newton._src.solvers.mujoco.solver_mujoco", "k") == "Newton: state and control transfer"

    rng = np.random.default_rng(5)
    names = [f"forward kernel {k.get_mangled_name()}" for k in expect] + ["forward kernel mystery_00aa11bb"]
    ms, calls = rng.uniform(0.01, 1.0, len(names)), rng.integers(1, 40, len(names)).astype(float)
    rows = [dict(name=n, calls=c, ms=m, share=m / ms.sum()) for n, c, m in zip(names, calls, ms)]
    got = {r["family"]: r for r in bench.aggregate_families(rows, fam)}
    labels = np.array([*expect.values(), "other"])
    for family in set(labels):
        sel = labels == family
        assert got[family]["kernels"] == sel.sum()
        np.testing.assert_allclose([got[family]["calls"], got[family]["ms"]], [calls[sel].sum(), ms[sel].sum()])
    np.testing.assert_allclose(sum(r["share"] for r in got.values()), 1.0)
    prof = dict(
        worlds=2,
        substeps=1,
        ms_per_step=ms.sum(),
        kernels=[dict(r, family=bench.family_of(r["name"], fam)) for r in rows],
    )
    prof["families"] = bench.aggregate_families(rows, fam)
    lines = bench.kernel_table(prof, "gpu")
    assert lines[3].endswith("| family |") and "| solver: line search | 1 |" in "\n".join(lines)


def test_the_kernel_profile_times_the_random_action_env_steps_and_sums_families():
    """The kernel profile's measurement on a CPU env with a stand-in for Warp's CUDA timing: the timer opens after
    the warm-up and closes after the timed steps, every kernel row is per control step with its family, and the
    families sum the rows."""
    from types import SimpleNamespace as R

    from mujoco_warp._src import solver

    import balance

    env = balance.make_env("PLS-R", 2, device="cpu", capture=False)
    calls, seen = [], []
    name = f"forward kernel {solver._linesearch_zero_jv.get_mangled_name()}"

    def end():
        calls.append(("end", env._steps))
        return [R(name=name, elapsed=0.5)] * 6 + [R(name="forward kernel mystery_00aa11bb", elapsed=1.0)] * 3

    def begin():
        calls.append(("begin", env._steps))
        seen.append(env.scene.graph is None)

    prof = bench.profile_env_kernels(env, 3, 2, begin, end)
    assert calls == [("begin", 2), ("end", 5)] and seen == [True]  # eager: every launch is timed
    rows = {r["name"]: r for r in prof["kernels"]}
    assert rows[name]["calls"] == 2 and rows[name]["ms"] == 1.0 and rows[name]["family"] == "solver: line search"
    assert rows["forward kernel mystery_00aa11bb"]["family"] == "other"
    assert prof["ms_per_step"] == 2.0 and prof["worlds"] == 2 and prof["substeps"] == SceneConfig.substeps
    fam = {r["family"]: r for r in prof["families"]}
    assert fam["solver: line search"]["ms"] == 1.0 and fam["other"]["calls"] == 1


def test_a_failing_kernel_profile_is_a_row_and_every_set_is_written_when_done(tmp_path, monkeypatch, capsys):
    """With kernels= and variants=, a variant whose kernel profile fails is a row with its error and the next variant
    still runs; the table and rows are on disk after each set (a stand-in for the CUDA-only profile)."""
    out_json, out_md = tmp_path / "b.json", tmp_path / "b.md"
    seen = []

    def fake_profile(worlds, substeps, device, steps, warmup, mode, **scene):
        seen.append(json.loads(out_json.read_text()) if out_json.exists() else None)
        if scene.get("iterations") == 4:
            raise RuntimeError("no such luck")
        kernels = [dict(name="forward kernel k_00aa11bb", calls=3.0, ms=0.5, share=1.0, family="other")]
        return dict(worlds=worlds, substeps=substeps, ms_per_step=0.5, families=[], kernels=kernels)

    monkeypatch.setattr(bench, "kernel_profile", fake_profile)
    monkeypatch.setattr(bench, "_has_cuda_timing", lambda device: True)
    argv = ["worlds=[2]", "steps=2", "warmup=1", "device=cpu", "kernels=2", f"json={out_json}", f"md={out_md}"]
    assert bench.main(argv + ["variants=['iterations=4','iterations=5']"]) == 0
    assert seen[0] is None and [r["variant"] for r in seen[1]] == ["baseline", "baseline"]  # written after set 1
    rows = json.loads(out_json.read_text())
    kinds = [(r["variant"], r["kind"]) for r in rows]
    assert kinds == [
        ("baseline", "physics"),
        ("baseline", "kernel profile"),
        ("iterations=4", "physics"),
        ("iterations=4", "kernel profile"),
        ("iterations=5", "physics"),
        ("iterations=5", "kernel profile"),
    ]
    assert rows[3]["error"] == "RuntimeError: no such luck" and "error" not in rows[5]
    md = out_md.read_text()
    assert "Kernel profile (iterations=4): RuntimeError: no such luck" in md
    assert md.count("| forward kernel k_00aa11bb | 3 | 0.500 | 100.0 % | other |") == 2


def test_a_failed_env_row_gets_a_held_scene_physics_row_labelled_so(tmp_path, monkeypatch):
    """With env=true the physics row comes from the env's own worlds; where the env row fails (here a stand-in
    raising the env's overflow), the physics row that replaces it is the held scene's, a different load, and its kind
    says so: the variants' summary does not set it against the baseline's env-world physics row."""
    out_json = tmp_path / "b.json"
    real = bench.bench_env

    def env_or_overflow(n, sub, device, steps, warmup, **kw):
        if kw["scene"].get("njmax") == 300:
            raise RuntimeError("CapacityError: physics buffer overflow in 1 of 2 worlds")
        return real(n, sub, device, steps, warmup, **kw)

    monkeypatch.setattr(bench, "bench_env", env_or_overflow)
    argv = ["worlds=[2]", "steps=2", "warmup=1", "device=cpu", "env=true", f"json={out_json}"]
    assert bench.main(argv + ["variants=['njmax=300']"]) == 0
    rows = json.loads(out_json.read_text())
    assert [(r["variant"], r["kind"], "error" in r) for r in rows] == [
        ("baseline", "physics", False),
        ("baseline", "env (PLS-R)", False),
        ("njmax=300", "physics (held scene)", False),
        ("njmax=300", "env (PLS-R)", True),
    ]
    text = "\n".join(bench.variant_tables(rows))
    assert "| physics (held scene) | 2 | 3 | – | " in text and "| env (PLS-R) | 2 | 3 | " in text
    assert "| physics | 2 | 3 | " in text and text.split("| physics | 2 | 3 | ")[1].split("\n")[0].endswith("| – |")
