"""`python -m soc_jax.render run_dir=R [seed=0] [step=S] [steps=1000] [width=480] [height=360]
[mp4=1] [html=0] [out=FILE]`: an mp4 of one deterministic episode of a trained policy, the active
option drawn on every frame; with html=1 also a self-contained HTML page of the same episode in
Brax's three.js viewer (`soc_jax.viewer`), to turn and zoom in a browser with no network.

Brax envs and DM Control tasks (`env=dmc/...`) alike. MuJoCo's offscreen renderer draws the
frames, through a camera that tracks the torso on a Brax env and through the task's own first
camera on a DM Control one. It needs an OpenGL backend without a screen: EGL
(Debian's libegl1 and libegl-mesa0, picked by default here) or OSMesa (libosmesa6; set
MUJOCO_GL=osmesa); both run on a CPU machine. The frame's top rows are a bar in the active
option's colour, with the same colours as `soc_jax.evaluate`'s option timeline, and its number.
The video goes to `<run_dir>/eval/episode_seed<seed>.mp4` and the page beside it as `.html`,
unless `out=FILE` names another path (its suffix replaced by each file's own). The page needs no
OpenGL here: `mp4=0 html=1` writes it alone.
"""

from __future__ import annotations

import os
import pathlib
import sys
from collections.abc import Callable
from typing import Any, NamedTuple

os.environ.setdefault("MUJOCO_GL", "egl")  # before mujoco is imported: no screen needed

from soc_jax import cli, console, errors  # noqa: E402

RENDER_KEYS = {
    "run_dir": str,
    "seed": int,
    "step": int,
    "steps": int,
    "width": int,
    "height": int,
    "mp4": int,
    "html": int,
    "out": str,
}
SWITCHES = ("mp4", "html")  # 0 or 1: which files to write
BAR_ROWS = 12  # height in pixels of the option bar at the top of each frame
FPS = 30


class RenderError(ValueError):
    pass


def parse_args(argv: list[str]) -> dict[str, Any]:
    defaults = {
        "seed": 0,
        "step": -1,
        "steps": 1000,
        "width": 480,
        "height": 360,
        "mp4": 1,
        "html": 0,
    }
    positive = ("steps", "width", "height")
    args = cli.parse_key_values(argv, RENDER_KEYS, defaults, RenderError, positive)
    for key in SWITCHES:
        if args[key] not in (0, 1):
            raise RenderError(f"{key}={args[key]}: expected 0 or 1")
    if not any(args[key] for key in SWITCHES):
        raise RenderError("mp4=0 html=0: nothing to write; set mp4=1 or html=1")
    return args


def option_colours(num_options: int):
    """RGB uint8 [K, 3]: matplotlib's tab10, as in the option timeline."""
    import matplotlib
    import numpy as np

    colours = matplotlib.colormaps["tab10"].colors
    return (255 * np.asarray([colours[w % 10] for w in range(num_options)])).astype(np.uint8)


class Snapshot(NamedTuple):
    """A DM Control task's physics in the two fields of a Brax pipeline state that drawing reads."""

    q: Any  # joint positions [nq]
    x: Any  # brax.base.Transform of every body but the world


class Scene(NamedTuple):
    """What drawing an env needs: its MuJoCo model, how to build its Brax System (only the
    viewer page needs it), the time one agent step takes, and `snapshot`, the physics of an env
    state as an object with q (joint positions, for the frames) and x (each body's pose, for the
    page)."""

    mj_model: Any
    system: Callable[[], Any]
    dt: float
    snapshot: Callable[[Any], Any]
    # A camera of the model's own (DM Control's scenes come with theirs) where it has one;
    # None tracks the first body, the torso of every Brax locomotion env.
    camera: int | None


def scene_of(env) -> Scene:
    """The Scene of a Brax env or a DM Control task (a `PlaygroundCore`)."""
    from envs import playground_core

    core = env.core
    if isinstance(core, playground_core.PlaygroundCore):
        from brax import base
        from brax.io import mjcf

        def snapshot(inner):  # Brax's layout of a pipeline state: bodies without the world
            data = inner.data
            x = base.Transform(pos=data.xpos[..., 1:, :], rot=data.xquat[..., 1:, :])
            return Snapshot(q=data.qpos, x=x)

        model = core.env.mj_model
        return Scene(
            model,
            lambda: mjcf.load_model(model),
            float(core.env.dt) * core.action_repeat,
            snapshot,
            0 if model.ncam > 0 else None,
        )
    brax_env = core.env
    return Scene(
        brax_env.sys.mj_model,
        lambda: brax_env.sys,
        float(brax_env.dt),
        lambda inner: inner.pipeline_state,
        None,
    )


def episode(pi, env, scene: Scene, steps: int, key) -> tuple[list[Any], list[int], float]:
    """One deterministic episode of `pi` on a 1-env batch: (physics snapshots, options, return)."""
    import jax
    import numpy as np

    step = jax.jit(env.step)
    k_reset, k_steps = jax.random.split(key)
    state = jax.jit(env.reset)(k_reset)
    policy_state = pi.initial_state(num_envs=1)
    physics, chosen, total = [], [], 0.0
    for k in jax.random.split(k_steps, steps):
        k_act, k_env = jax.random.split(k)
        action, policy_state = pi.act(state.obs, k_act, policy_state)
        physics.append(jax.tree.map(lambda x: np.asarray(x[0]), scene.snapshot(state.inner)))
        chosen.append(int(policy_state.option[0]))
        state = step(state, action, k_env)
        total += float(state.reward[0])
        if float(state.terminated[0] + state.truncated[0] + state.nonfinite[0]) > 0:
            break
    return physics, chosen, total


def frames(
    mj_model,
    physics: list[Any],
    chosen: list[int],
    colours,
    width: int,
    height: int,
    camera_id: int | None = None,
):
    """RGB frames [T, H, W, 3] uint8 of each state, an option bar on top: through the model's
    camera `camera_id`, or, without one, a camera that tracks the first body."""
    import mujoco
    import numpy as np

    data = mujoco.MjData(mj_model)
    camera = mujoco.MjvCamera()
    if camera_id is None:
        camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
        camera.trackbodyid = 1  # the first body after the world
        camera.distance = 1.5 * max(float(mj_model.stat.extent), 1.0)
        camera.elevation = -15.0
    else:
        camera.type = mujoco.mjtCamera.mjCAMERA_FIXED
        camera.fixedcamid = camera_id
    out = []
    with mujoco.Renderer(mj_model, height=height, width=width) as renderer:
        for state, option in zip(physics, chosen, strict=True):
            data.qpos[:] = state.q
            mujoco.mj_forward(mj_model, data)
            renderer.update_scene(data, camera=camera)
            frame = np.array(renderer.render())
            out.append(option_bar(frame, option, colours))
    return out


# 3x5 pixel digits, one string of rows per digit ("#" lit): enough to print the option number
# on the bar without a font library.
DIGITS = (
    ("###", "#.#", "#.#", "#.#", "###"),
    (".#.", "##.", ".#.", ".#.", "###"),
    ("###", "..#", "###", "#..", "###"),
    ("###", "..#", "###", "..#", "###"),
    ("#.#", "#.#", "###", "..#", "..#"),
    ("###", "#..", "###", "..#", "###"),
    ("###", "#..", "###", "#.#", "###"),
    ("###", "..#", ".#.", ".#.", ".#."),
    ("###", "#.#", "###", "#.#", "###"),
    ("###", "#.#", "###", "..#", "###"),
)
DIGIT_SCALE = 2  # 6x10 pixels a digit, inside the 12-row bar


def option_bar(frame, option: int, colours):
    """`frame` with its top BAR_ROWS rows in the option's colour and the option's number on
    them, black or white, whichever reads on that colour (the timeline's legend names colours
    by number; on the video the number says it directly)."""
    import numpy as np

    frame[:BAR_ROWS] = colours[option]
    luminance = float(np.dot(colours[option], (0.299, 0.587, 0.114)))
    ink = np.uint8(0 if luminance > 128 else 255)
    top, left = (BAR_ROWS - 5 * DIGIT_SCALE) // 2, 4
    for digit in str(int(option)):
        lit = np.array([[c == "#" for c in row] for row in DIGITS[int(digit)]])
        mask = np.kron(lit, np.ones((DIGIT_SCALE, DIGIT_SCALE), dtype=bool))
        area = frame[top : top + mask.shape[0], left : left + mask.shape[1]]
        area[mask[: area.shape[0], : area.shape[1]]] = ink
        left += mask.shape[1] + DIGIT_SCALE
    return frame


def write_mp4(path: pathlib.Path, images: list[Any], fps: int = FPS) -> None:
    """H.264 mp4 through PyAV, written to a temporary name and renamed when complete."""
    import av

    tmp = path.with_name(path.stem + ".tmp.mp4")
    height, width = images[0].shape[:2]
    with av.open(str(tmp), mode="w") as container:
        stream = container.add_stream("libx264", rate=fps)
        stream.width, stream.height = width - width % 2, height - height % 2
        stream.pix_fmt = "yuv420p"
        for image in images:
            frame = av.VideoFrame.from_ndarray(image[: stream.height, : stream.width], "rgb24")
            container.mux(stream.encode(frame))
        container.mux(stream.encode())
    tmp.replace(path)


def write_html(
    path: pathlib.Path, scene: Scene, physics: list[Any], chosen: list[int], colours, title: str
) -> None:
    """The episode as a self-contained page of Brax's viewer, written whole or not at all."""
    from soc_jax import viewer

    hex_colours = [f"#{r:02x}{g:02x}{b:02x}" for r, g, b in colours]
    system = viewer.system_json(scene.system(), physics, scene.dt)
    tmp = path.with_name(path.stem + ".tmp.html")
    tmp.write_text(viewer.page(system, chosen, hex_colours, title), encoding="utf-8")
    tmp.replace(path)


def render_run(args: dict[str, Any]) -> tuple[list[pathlib.Path], float, int]:
    """Load, act, draw, write; returns (the files written, episode return, frames)."""
    import jax

    import envs
    from soc_jax import policy

    run_dir = pathlib.Path(args["run_dir"])
    try:
        pi = policy.load(
            run_dir, seed=args["seed"], step=None if args["step"] < 0 else args["step"]
        )
    except policy.PolicyError as err:
        raise RenderError(str(err)) from None
    cfg = pi.cfg
    if cfg.env in envs.PROBE_ENVS:
        raise RenderError(f"env={cfg.env} is a probe env with no physics to draw")
    env = envs.make_env(cfg.env, backend=cfg.backend, episode_length=cfg.episode_length, num_envs=1)
    key = jax.random.fold_in(jax.random.key(cfg.seed + args["seed"]), pi.step)
    scene = scene_of(env)
    physics, chosen, total = episode(pi, env, scene, min(args["steps"], cfg.episode_length), key)
    out = pathlib.Path(args.get("out") or run_dir / "eval" / f"episode_seed{args['seed']}.mp4")
    out.parent.mkdir(parents=True, exist_ok=True)
    colours = option_colours(cfg.num_options)
    written = []
    if args["mp4"]:
        images = frames(
            scene.mj_model,
            physics,
            chosen,
            colours,
            args["width"],
            args["height"],
            scene.camera,
        )
        written.append(out.with_suffix(".mp4"))
        write_mp4(written[-1], images)
    if args["html"]:
        title = f"{cfg.env} seed {args['seed']} step {pi.step}: return {total:.1f}"
        written.append(out.with_suffix(".html"))
        write_html(written[-1], scene, physics, chosen, colours, title)
    return written, total, len(physics)


def main(argv: list[str] | None = None) -> int:
    console.quiet_libraries()  # before JAX is imported
    argv = cli.arguments_unless_help(argv, __doc__)
    if argv is None:
        return 0
    try:
        written, total, count = render_run(parse_args(argv))
    except (RenderError, OSError) as err:
        errors.report(str(err), err)
        return 2
    print(f"wrote {', '.join(map(str, written))}: {count} frames, episode return {total:.1f}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
