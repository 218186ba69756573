"""A rollout's fingerprint, to tell whether a change of the software stack (a Warp release, say) or of a scene
setting (buffer sizes, say) leaves the dynamics the same to the bit: the env stepped with uniform random actions in
[-1, 1] (seeded), every step's policy observation, reward and done written to an .npz; two of them compared step by
step.

    python results/warp_release/rollout_fingerprint.py record OUT.npz [MODE] [WORLDS] [STEPS] [KEY=VALUE ...]
    python results/warp_release/rollout_fingerprint.py compare A.npz B.npz

MODE WORLDS STEPS default to PLS-R 8 600 (CPU: ~2 min); KEY=VALUE are scene settings (``njmax=128 nconmax=32``).
E.g. with warp-lang 1.19.0 and 1.20.1 installed in two environments, ``record`` in each, then ``compare``."""

import sys

import numpy as np


def record(out: str, mode: str = "PLS-R", worlds: int = 8, steps: int = 600, scene: str = "") -> None:
    import warp as wp

    import balance
    from balance import player
    from balance.config.tools import scene_variant

    env = balance.make_env(mode, worlds, device="cpu", scene=scene_variant(scene, "scene settings") if scene else {})
    env.reset_all()
    obs, rew, done = [], [], []
    for _, _, o, r, d in player.drive(env, None, steps):
        obs.append(o["policy"].numpy().copy())
        rew.append(r.numpy().copy())
        done.append(d.numpy().copy())
    np.savez(
        out, obs=np.array(obs), rew=np.array(rew), done=np.array(done), warp=wp.__version__, mode=mode, scene=scene
    )
    print(
        f"{out}: {mode}, {worlds} worlds, {steps} steps, {int(np.sum(done))} episode ends, warp-lang {wp.__version__}"
        + (f", scene {scene}" if scene else "")
    )


def compare(a_path: str, b_path: str) -> bool:
    a, b = np.load(a_path), np.load(b_path)

    def label(x):
        scene = str(x["scene"]) if "scene" in x else ""
        return f"warp-lang {x['warp']}" + (f", scene {scene}" if scene else "")

    print(f"{a_path} ({label(a)}) against {b_path} ({label(b)}):")
    same = True
    for k in ("obs", "rew", "done"):
        if a[k].shape != b[k].shape:
            print(f"  {k}: shapes differ, {a[k].shape} against {b[k].shape}")
            same = False
            continue
        diff = np.abs(a[k].astype(np.float64) - b[k].astype(np.float64)).reshape(len(a[k]), -1).max(axis=1)
        if not diff.any():
            print(f"  {k} {a[k].shape}: identical")
        else:
            same = False
            print(f"  {k}: first differs at step {int(np.argmax(diff > 0))}, at most by {diff.max():.3g}")
    return same


if __name__ == "__main__":
    if len(sys.argv) >= 3 and sys.argv[1] == "record":
        pos = [a for a in sys.argv[3:] if "=" not in a]
        settings = " ".join(a for a in sys.argv[3:] if "=" in a)
        if len(pos) > 3 or (settings and sys.argv[3 : 3 + len(pos)] != pos):
            sys.exit(__doc__)
        from balance.runs import UsageError

        try:
            record(sys.argv[2], *(t(v) for t, v in zip((str, int, int), pos)), scene=settings)
        except UsageError as e:  # a bad scene setting: one line
            sys.exit(f"error: {e}")
    elif len(sys.argv) == 4 and sys.argv[1] == "compare":
        sys.exit(0 if compare(sys.argv[2], sys.argv[3]) else 1)
    else:
        sys.exit(__doc__)
