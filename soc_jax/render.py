"""`python -m soc_jax.render run_dir=R [seed=0] [step=S] [steps=1000] [width=480] [height=360]
[mp4=1] [html=0] [out=FILE]`: an mp4 of one deterministic episode of a trained policy, the active
option drawn on every frame; with html=1 also a self-contained HTML page of the same episode in
Brax's three.js viewer (`soc_jax.viewer`), to turn and zoom in a browser with no network.

MuJoCo's offscreen renderer draws the frames. It needs an OpenGL backend without a screen: EGL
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
from typing import Any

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


def episode(pi, env, steps: int, key) -> tuple[list[Any], list[int], float]:
    """One deterministic episode of `pi` on a 1-env batch: (physics states, options, return)."""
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
        physics.append(jax.tree.map(lambda x: np.asarray(x[0]), state.inner.pipeline_state))
        chosen.append(int(policy_state.option[0]))
        state = step(state, action, k_env)
        total += float(state.reward[0])
        if float(state.terminated[0] + state.truncated[0] + state.nonfinite[0]) > 0:
            break
    return physics, chosen, total


def frames(mj_model, physics: list[Any], chosen: list[int], colours, width: int, height: int):
    """RGB frames [T, H, W, 3] uint8: the tracked body of each state, an option bar on top."""
    import mujoco
    import numpy as np

    data = mujoco.MjData(mj_model)
    camera = mujoco.MjvCamera()
    camera.type = mujoco.mjtCamera.mjCAMERA_TRACKING
    camera.trackbodyid = 1  # the first body after the world: the torso of every locomotion env
    camera.distance = 1.5 * max(float(mj_model.stat.extent), 1.0)
    camera.elevation = -15.0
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
    path: pathlib.Path, env, physics: list[Any], chosen: list[int], colours, title: str
) -> None:
    """The episode as a self-contained page of Brax's viewer, written whole or not at all."""
    from soc_jax import viewer

    brax_env = env.core.env
    hex_colours = [f"#{r:02x}{g:02x}{b:02x}" for r, g, b in colours]
    system = viewer.system_json(brax_env.sys, physics, float(brax_env.dt))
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
    if cfg.env in envs.names.DMC_ENVS:
        raise RenderError(
            f"env={cfg.env}: render draws Brax envs only; a DM Control task's episode is not "
            "drawn yet (evaluate reports its return and options)"
        )
    env = envs.make_env(cfg.env, backend=cfg.backend, episode_length=cfg.episode_length, num_envs=1)
    key = jax.random.fold_in(jax.random.key(cfg.seed + args["seed"]), pi.step)
    physics, chosen, total = episode(pi, env, min(args["steps"], cfg.episode_length), key)
    out = pathlib.Path(args.get("out") or run_dir / "eval" / f"episode_seed{args['seed']}.mp4")
    out.parent.mkdir(parents=True, exist_ok=True)
    colours = option_colours(cfg.num_options)
    written = []
    if args["mp4"]:
        images = frames(
            env.core.env.sys.mj_model,
            physics,
            chosen,
            colours,
            args["width"],
            args["height"],
        )
        written.append(out.with_suffix(".mp4"))
        write_mp4(written[-1], images)
    if args["html"]:
        title = f"{cfg.env} seed {args['seed']} step {pi.step}: return {total:.1f}"
        written.append(out.with_suffix(".html"))
        write_html(written[-1], env, physics, chosen, colours, title)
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
