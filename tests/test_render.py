"""soc_jax.render: frames of real Brax physics with the option bar, written as an mp4 and read
back; bad arguments and probe envs get one-line errors. Needs an offscreen OpenGL (EGL here)."""

import jax
import numpy as np
import pytest

import envs
from soc_jax import render

mujoco = pytest.importorskip("mujoco")


def _offscreen_gl_works() -> bool:
    try:
        model = mujoco.MjModel.from_xml_string("<mujoco><worldbody/></mujoco>")
        with mujoco.Renderer(model, 8, 8):
            return True
    except Exception:  # no EGL/OSMesa library on this machine
        return False


needs_gl = pytest.mark.skipif(not _offscreen_gl_works(), reason="no offscreen OpenGL (EGL/OSMesa)")


@needs_gl
def test_frames_carry_the_option_bar_and_the_mp4_reads_back(tmp_path):
    import av

    env = envs.make_env("hopper", backend="spring", num_envs=1, episode_length=5)
    state = jax.jit(env.reset)(jax.random.key(0))
    physics = [jax.tree.map(lambda x: np.asarray(x[0]), state.inner.pipeline_state)] * 4
    chosen = [0, 0, 1, 2]
    colours = render.option_colours(3)
    images = render.frames(env.core.env.sys.mj_model, physics, chosen, colours, 64, 48)
    assert len(images) == 4 and images[0].shape == (48, 64, 3)
    # The bar: the option's colour, and its one-digit number from column 4 on, in DIGIT_SCALE
    # x DIGIT_SCALE blocks of black or white, whichever is farther from the colour.
    number_end = 4 + 3 * render.DIGIT_SCALE
    for image, option in zip(images, chosen, strict=True):
        bar, colour = image[: render.BAR_ROWS], np.asarray(colours[option])
        np.testing.assert_array_equal(
            bar[:, number_end:], np.broadcast_to(colour, (render.BAR_ROWS, 64 - number_end, 3))
        )
        number = bar[:, :number_end].reshape(-1, 3)
        ink = number[np.any(number != colour, axis=-1)]
        luminance = colour @ np.array([0.299, 0.587, 0.114])
        assert np.all(ink == (0 if luminance > 128 else 255))
        lit = sum(row.count("#") for row in render.DIGITS[option])
        assert len(ink) == lit * render.DIGIT_SCALE**2
    assert images[0][render.BAR_ROWS :].std() > 0  # the scene itself, not a blank frame
    path = tmp_path / "episode.mp4"
    render.write_mp4(path, images)
    with av.open(str(path)) as video:
        decoded = [f.to_ndarray(format="rgb24") for f in video.decode(video=0)]
    assert len(decoded) == 4 and decoded[0].shape == (48, 64, 3)
    # Lossy, but the bar's colour survives: option 2's green in the last frame's top rows.
    np.testing.assert_allclose(
        decoded[-1][2:8, number_end + 4 : 50].mean(axis=(0, 1)), colours[2], atol=25
    )
    assert not list(tmp_path.glob("*.tmp.mp4"))


@pytest.mark.parametrize(
    "argv,message",
    [
        ([], "run_dir=... is required"),
        (["run_dir=R", "fps=3"], "bad argument 'fps=3'"),
        (["run_dir=R", "steps=0"], "steps=0: expected a positive integer"),
        (["run_dir=R", "width=wide"], "width='wide': expected int"),
        (["run_dir=R", "html=2"], "html=2: expected 0 or 1"),
        (["run_dir=R", "mp4=0"], "mp4=0 html=0: nothing to write; set mp4=1 or html=1"),
    ],
)
def test_bad_arguments_get_one_line_errors(argv, message, capsys):
    assert render.main(argv) == 2
    assert message in capsys.readouterr().err


def test_a_missing_run_directory_is_named(tmp_path, capsys):
    assert render.main([f"run_dir={tmp_path / 'nowhere'}"]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith("error: run_dir=") and "nowhere" in err and len(err.splitlines()) == 1
