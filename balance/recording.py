"""Headless video and USD recordings of the balance scene.

* :class:`SoftwareRenderer`: a small CPU renderer (numpy + Pillow, no OpenGL, no display) that draws one world of
  the scene from its collision shapes (boxes, capsules, the roller cylinder, the ground) with flat Lambert shading
  and painter's-algorithm depth order. It reads the Newton model's shape table once and each frame's ``body_q``,
  so it works the same for a CPU or a CUDA env.
* :func:`write_video`: frames to an H.264 MP4 (imageio + imageio-ffmpeg) and a small looping GIF (Pillow).
* :func:`record_usd`: a rollout as a time-sampled USD stage through ``newton.viewer.ViewerUSD`` (opens in usdview).
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from .evaluation import reset_memory

# newton.GeoType values (checked against newton.GeoType at run time)
_SPHERE, _CAPSULE, _CYLINDER, _BOX, _PLANE = 3, 4, 6, 7, 1

_COLORS = {
    "board": (176, 124, 72),
    "roller": (70, 74, 82),
    "foot": (60, 64, 72),
    "torso": (215, 108, 50),
    "robot": (196, 202, 214),
}


def _body_color(name: str) -> tuple[int, int, int]:
    if name in ("board", "roller"):
        return _COLORS[name]
    if "foot" in name or "gripper" in name:
        return _COLORS["foot"]
    if name in ("torso_link", "upper_body_link"):
        return _COLORS["torso"]
    return _COLORS["robot"]


def _box_mesh(h):
    hx, hy, hz = h
    v = np.array([[sx * hx, sy * hy, sz * hz] for sx in (-1, 1) for sy in (-1, 1) for sz in (-1, 1)], dtype=np.float64)
    # vertex index = 4 * (x > 0) + 2 * (y > 0) + (z > 0); faces wound counter-clockwise seen from outside
    faces = [(0, 1, 3, 2), (4, 6, 7, 5), (0, 4, 5, 1), (2, 3, 7, 6), (0, 2, 6, 4), (1, 5, 7, 3)]
    return v, faces


def _cylinder_mesh(radius, half, n=16, caps=True):
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    ring = np.stack([radius * np.cos(a), radius * np.sin(a)], axis=1)
    v = np.concatenate([np.column_stack([ring, np.full(n, -half)]), np.column_stack([ring, np.full(n, half)])])
    faces = [(i, (i + 1) % n, n + (i + 1) % n, n + i) for i in range(n)]
    if caps:
        faces.append(tuple(range(n - 1, -1, -1)))
        faces.append(tuple(range(n, 2 * n)))
    return v, faces


def _capsule_mesh(radius, half, n=12, rings=3):
    """A cylinder of length 2 * half along z with hemispherical caps (``rings`` latitude bands each)."""
    a = np.linspace(0.0, 2.0 * math.pi, n, endpoint=False)
    bottom = np.linspace(-math.pi / 2, 0.0, rings + 1)[1:]  # latitudes, the pole left out, the equator in
    top = np.linspace(0.0, math.pi / 2, rings + 1)[:-1]
    rows = [(-half + radius * math.sin(p), radius * math.cos(p)) for p in bottom]
    rows += [(half + radius * math.sin(p), radius * math.cos(p)) for p in top]
    verts = [(r * math.cos(t), r * math.sin(t), z) for z, r in rows for t in a]
    nr = len(rows)
    faces = [
        (k * n + i, k * n + (i + 1) % n, (k + 1) * n + (i + 1) % n, (k + 1) * n + i)
        for k in range(nr - 1)
        for i in range(n)
    ]
    faces.append(tuple(range(n - 1, -1, -1)))  # small flat disks close the poles
    faces.append(tuple(range((nr - 1) * n, nr * n)))
    return np.array(verts, dtype=np.float64), faces


def _sphere_mesh(radius, n=12):
    return _capsule_mesh(radius, 0.0, n=n, rings=4)


def _subdivide(v, faces, max_len=0.08):
    """Split quads until no edge is longer than ``max_len`` [m], so painter's sorting of big faces (the board)
    against small ones (the feet on it) works."""
    verts = [tuple(p) for p in v]
    out = []
    stack = list(faces)
    while stack:
        f = stack.pop()
        if len(f) != 4:
            out.append(f)
            continue
        a, b, c, d = (np.asarray(verts[k]) for k in f)
        lu, lv = np.linalg.norm(b - a), np.linalg.norm(d - a)
        if max(lu, lv) <= max_len:
            out.append(f)
            continue
        if lu >= lv:  # split ab and dc
            verts += [tuple((a + b) / 2), tuple((d + c) / 2)]
            m1, m2 = len(verts) - 2, len(verts) - 1
            stack += [(f[0], m1, m2, f[3]), (m1, f[1], f[2], m2)]
        else:  # split ad and bc
            verts += [tuple((a + d) / 2), tuple((b + c) / 2)]
            m1, m2 = len(verts) - 2, len(verts) - 1
            stack += [(f[0], f[1], m2, m1), (m1, m2, f[2], f[3])]
    return np.array(verts, dtype=np.float64), out


def _quat_to_mat(q):
    """(..., 4) quaternions (x, y, z, w) to (..., 3, 3) rotation matrices."""
    x, y, z, w = q[..., 0], q[..., 1], q[..., 2], q[..., 3]
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)], -1),
            np.stack([2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)], -1),
            np.stack([2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)], -1),
        ],
        -2,
    )


class SoftwareRenderer:
    """Draw world ``world`` of a Newton model (shape table read once) from ``body_q`` arrays.

    ``render(body_q, text=None) -> (H, W, 3) uint8``. The camera looks at ``target`` from ``eye`` (world frame,
    z up); by default it sits in front of the robot and to its side, so the board's rocking (about x) shows.
    """

    def __init__(
        self,
        model,
        bodies_per_world: int,
        world: int = 0,
        width: int = 640,
        height: int = 480,
        eye=(1.55, 1.05, 0.95),
        target=(0.0, 0.0, 0.42),
        fov_deg: float = 38.0,
        body_names=None,
    ):
        import newton

        assert int(newton.GeoType.BOX) == _BOX and int(newton.GeoType.CAPSULE) == _CAPSULE
        self.width, self.height = int(width), int(height)
        self.world = world
        self.bodies_per_world = bodies_per_world
        names = {v: k for k, v in (body_names or {}).items()}
        st = model.shape_type.numpy()
        sb = model.shape_body.numpy()
        sc = model.shape_scale.numpy()
        tf = model.shape_transform.numpy()
        lo, hi = world * bodies_per_world, (world + 1) * bodies_per_world
        self.parts = []  # (local body index, vertices in the body frame (V, 3), faces, rgb)
        for i in range(model.shape_count):
            b = int(sb[i])
            if not lo <= b < hi:
                continue
            t = int(st[i])
            if t == _BOX:
                v, f = _box_mesh(sc[i][:3])
            elif t == _CAPSULE:
                v, f = _capsule_mesh(float(sc[i][0]), float(sc[i][1]))
            elif t == _CYLINDER:
                v, f = _cylinder_mesh(float(sc[i][0]), float(sc[i][1]))
            elif t == _SPHERE:
                v, f = _sphere_mesh(float(sc[i][0]))
            else:
                continue
            v, f = _subdivide(v, f)
            rot = _quat_to_mat(tf[i][3:7].astype(np.float64))
            v = v @ rot.T + tf[i][:3]
            self.parts.append((b - lo, v, f, _body_color(names.get(b - lo, ""))))
        self._flat = self._flatten()
        self.set_camera(eye, target, fov_deg)
        self._background = self._make_background()

    def _flatten(self):
        verts, body, faces, colors = [], [], [], []
        off = 0
        for b, v, f, c in self.parts:
            verts.append(v)
            body.append(np.full(len(v), b))
            for face in f:
                faces.append([off + k for k in face])
                colors.append(c)
            off += len(v)
        return (np.concatenate(verts), np.concatenate(body), faces, np.array(colors, dtype=np.float64))

    def set_camera(self, eye, target, fov_deg: float) -> None:
        self.eye = np.asarray(eye, dtype=np.float64)
        fwd = np.asarray(target, dtype=np.float64) - self.eye
        fwd /= np.linalg.norm(fwd)
        right = np.cross(fwd, (0.0, 0.0, 1.0))
        right /= np.linalg.norm(right)
        up = np.cross(right, fwd)
        self.cam = np.stack([right, up, fwd])  # rows: camera x (right), y (up), z (forward)
        self.focal = 0.5 * self.height / math.tan(math.radians(fov_deg) / 2)
        self.light = np.array([0.35, 0.55, 0.76])
        self.light /= np.linalg.norm(self.light)

    def _project(self, p):
        c = (p - self.eye) @ self.cam.T
        z = np.maximum(c[..., 2], 1e-6)
        u = self.width / 2 + self.focal * c[..., 0] / z
        v = self.height / 2 - self.focal * c[..., 1] / z
        return np.stack([u, v], -1), c[..., 2]

    def _make_background(self):
        from PIL import Image, ImageDraw

        img = Image.new("RGB", (self.width, self.height))
        d = ImageDraw.Draw(img)
        for y in range(self.height):  # sky gradient
            t = y / max(self.height - 1, 1)
            d.line([(0, y), (self.width, y)], fill=(int(150 + 70 * t), int(180 + 50 * t), int(215 + 30 * t)))
        # ground: checker tiles of 0.25 m within +-3 m, drawn far to near
        s, n = 0.25, 12
        tiles = []
        for i in range(-n, n):
            for j in range(-n, n):
                quad = np.array(
                    [
                        [i * s, j * s, 0],
                        [(i + 1) * s, j * s, 0],
                        [(i + 1) * s, (j + 1) * s, 0],
                        [i * s, (j + 1) * s, 0],
                    ],
                    dtype=np.float64,
                )
                uv, z = self._project(quad)
                if (z <= 0.05).any():
                    continue
                tiles.append((z.mean(), uv, (i + j) % 2))
        for _, uv, odd in sorted(tiles, key=lambda t: -t[0]):
            d.polygon([tuple(p) for p in uv], fill=(132, 146, 128) if odd else (150, 164, 146))
        return img

    def render(self, body_q: np.ndarray, text: str | None = None, arrow=None) -> np.ndarray:
        """``body_q``: (bodies_per_world, 7) poses of this world's bodies [px py pz qx qy qz qw].
        ``arrow``: optional (origin (3,), vector (3,) [m]) drawn on top, e.g. a push force."""
        from PIL import ImageDraw

        verts, body, faces, colors = self._flat
        bq = np.asarray(body_q, dtype=np.float64)
        rot = _quat_to_mat(bq[:, 3:7])
        world = np.einsum("nij,nj->ni", rot[body], verts) + bq[body, :3]
        uv, depth = self._project(world)
        img = self._background.copy()
        d = ImageDraw.Draw(img)
        polys = []
        for k, face in enumerate(faces):
            p = world[face]
            nrm = np.cross(p[1] - p[0], p[2] - p[0])
            ln = np.linalg.norm(nrm)
            if ln < 1e-12:
                continue
            nrm /= ln
            center = p.mean(0)
            if np.dot(nrm, center - self.eye) >= 0:  # back face
                continue
            z = depth[face]
            if (z <= 0.05).any():
                continue
            shade = 0.45 + 0.55 * max(0.0, float(np.dot(nrm, self.light)))
            polys.append((float(z.mean()), [tuple(q) for q in uv[face]], tuple(int(c) for c in colors[k] * shade)))
        for _, pts, col in sorted(polys, key=lambda t: -t[0]):
            d.polygon(pts, fill=col, outline=col)
        if arrow is not None:
            o, vec = (np.asarray(a, dtype=np.float64) for a in arrow)
            (a, b), _ = self._project(np.stack([o, o + vec]))
            d.line([tuple(a), tuple(b)], fill=(220, 30, 30), width=4)
            d.ellipse([b[0] - 5, b[1] - 5, b[0] + 5, b[1] + 5], fill=(220, 30, 30))
        if text:
            d.rectangle([0, 0, self.width, 18], fill=(20, 20, 24))
            d.text((6, 3), text, fill=(240, 240, 240))
        return np.asarray(img)


def write_video(
    frames,
    mp4_path: Path,
    fps: int = 60,
    gif_path: Path | None = None,
    gif_width: int = 320,
    gif_fps: int = 15,
    gif_seconds: float = 8.0,
) -> None:
    """Frames ((H, W, 3) uint8) to an H.264 MP4 and, optionally, a small looping GIF (the first ``gif_seconds``
    at ``gif_fps``, ``gif_width`` pixels wide)."""
    import imageio

    mp4_path = Path(mp4_path)
    mp4_path.parent.mkdir(parents=True, exist_ok=True)
    try:
        writer = imageio.get_writer(
            str(mp4_path),
            format="FFMPEG",
            mode="I",
            fps=fps,
            codec="libx264",
            quality=7,
            pixelformat="yuv420p",
            macro_block_size=16,
        )
    except Exception as e:  # imageio-ffmpeg missing
        raise RuntimeError(f"cannot write MP4 ({e}); install imageio-ffmpeg") from None
    with writer:
        for f in frames:
            writer.append_data(np.asarray(f))
    if gif_path is not None:
        from PIL import Image

        step = max(1, round(fps / gif_fps))
        imgs = []
        for f in frames[: int(gif_seconds * fps)][::step]:
            im = Image.fromarray(np.asarray(f))
            h = round(im.height * gif_width / im.width)
            imgs.append(im.resize((gif_width, h), Image.BILINEAR).quantize(colors=128))
        if imgs:
            imgs[0].save(gif_path, save_all=True, append_images=imgs[1:], duration=round(1000 * step / fps), loop=0)


def rollout_frames(
    env, policy, frames: int, width: int = 640, height: int = 480, label: str = "", world: int = 0
) -> tuple[list[np.ndarray], dict]:
    """Reset ``env``, run ``policy`` (deterministic) for ``frames - 1`` steps and render world ``world`` at every
    state (the first frame is the initial state). Episodes that end are reset by the env and the video goes on."""
    import torch

    sc = env.scene
    lay = sc.layout
    r = SoftwareRenderer(sc.model, lay.bodies_per_world, world=world, width=width, height=height, body_names=lay.body)
    env.reset_all()
    env.push_force.zero_()
    obs = env.get_observations()
    reset_memory(policy)
    dt = env.step_dt
    out, episode, t_ep, ends = [], 1, 0, 0

    def body_q():
        return sc.state_0.body_q.numpy().reshape(env.num_envs, lay.bodies_per_world, 7)[world]

    out.append(r.render(body_q(), f"{label}  episode {episode}  t = {0.0:5.2f} s"))
    with torch.inference_mode():
        for _ in range(frames - 1):
            obs, _, dones, _ = env.step(policy(obs))
            reset_memory(policy, dones)
            t_ep += 1
            if bool(dones[world]):
                episode, t_ep, ends = episode + 1, 0, ends + 1
            out.append(r.render(body_q(), f"{label}  episode {episode}  t = {t_ep * dt:5.2f} s"))
    return out, {"frames": len(out), "episodes_started": episode, "episodes_ended": ends}


def record_usd(env, policy, path: Path, frames: int, world: int = 0) -> dict:
    """Reset ``env``, run ``policy`` for ``frames - 1`` steps and write every state of world ``world`` as a
    time-sampled USD stage (``newton.viewer.ViewerUSD``, 1 time code per control step at ``1 / step_dt`` fps)."""
    import newton
    import torch

    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fps = round(1.0 / env.step_dt)
    viewer = newton.viewer.ViewerUSD(output_path=str(path), fps=fps, num_frames=None)
    viewer.set_model(env.scene.model)
    if env.num_envs > 1:
        viewer.set_visible_worlds([world])
    env.reset_all()
    env.push_force.zero_()
    obs = env.get_observations()
    reset_memory(policy)
    t = 0.0
    with torch.inference_mode():
        for k in range(frames):
            if k:
                obs, _, dones, _ = env.step(policy(obs))
                reset_memory(policy, dones)
                t += env.step_dt
            viewer.begin_frame(t)
            viewer.log_state(env.scene.state_0)
            viewer.end_frame()
    viewer.close()
    return {"frames": frames, "fps": fps, "path": str(path)}
