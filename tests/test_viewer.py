"""soc_jax.viewer through `soc_jax.render html=1`: the page of a real Brax episode names no
network address, its import map holds every module the inlined modules import, and the embedded
system decodes to Brax's json of the episode's states. Where node is installed, the inlined
modules link and run through the import map, and the page's own script shows the active option.
Needs no OpenGL (mp4=0)."""

import base64
import json
import pathlib
import re
import shutil
import subprocess
import zlib

import helpers
import pytest

import envs
from soc_jax import render, viewer

# SOC's keys of a tiny replay and assigner on helpers.TINY_BRAX.
TINY_BRAX = [
    *helpers.TINY_BRAX,
    "buffer_size=64",
    "batch_size=4",
    "learning_starts=8",
    "latent_dim=2",
    "assigner_hidden=8",
    "assigner_window=32",
    "assigner_batch=8",
]
STEPS = 4
NODE = shutil.which("node")


@pytest.fixture(scope="module")
def page(tmp_path_factory) -> str:
    run_dir = tmp_path_factory.mktemp("viewer") / "run"
    helpers.untrained_run(run_dir, TINY_BRAX)
    assert render.main([f"run_dir={run_dir}", "mp4=0", "html=1", f"steps={STEPS}"]) == 0
    assert not list((run_dir / "eval").glob("*.mp4"))
    return (run_dir / "eval" / "episode_seed0.html").read_text(encoding="utf-8")


def _script(page: str, attributes: str) -> str:
    return re.search(rf"<script {attributes}>(.*?)</script>", page, re.S).group(1)


def _import_map(page: str) -> dict[str, str]:
    return json.loads(_script(page, 'type="importmap"'))["imports"]


def _decode_module(url: str) -> str:
    prefix = "data:text/javascript;base64,"
    assert url.startswith(prefix)
    return base64.b64decode(url[len(prefix) :]).decode("utf-8")


def test_the_page_is_self_contained_and_carries_the_episode(page):
    assert "http://" not in page and "https://" not in page
    imports = _import_map(page)
    sources = {name: _decode_module(url) for name, url in imports.items()}
    assert {"three", "lilgui", "brax/viewer.js"} <= set(sources)
    used = {s for name, src in sources.items() for s in viewer.import_specifiers(src)}
    used |= set(viewer.import_specifiers(_script(page, 'type="module"')))
    assert {"three", "lilgui", "brax/system.js", "brax/viewer.js"} <= used
    assert used <= set(imports)

    episode = json.loads(_script(page, 'type="application/json" id="episode"'))
    system = json.loads(zlib.decompress(base64.b64decode(episode["system"])))
    assert len(system["states"]["x"]) == STEPS == len(episode["options"])
    assert set(episode["options"]) <= {0, 1, 2} and len(episode["colours"]) == 3
    env = envs.make_env("inverted_pendulum", backend="spring", episode_length=8, num_envs=1)
    assert system["opt"]["timestep"] == pytest.approx(float(env.core.env.dt))  # plays real time
    assert set(system["geoms"]) >= {"cart", "pole"}


def test_import_specifiers_finds_every_form_and_brax_imports_become_bare():
    source = """import * as THREE from 'three';
import {A,
  B} from "./a.js";
export {C} from './c.js';
import 'side-effect';
const m = await import('lazy');
// a comment that says import of nothing
"""
    assert viewer.import_specifiers(source) == ["three", "./a.js", "./c.js", "side-effect", "lazy"]
    rewritten = viewer.brax_module("viewer.js")
    assert "'./" not in rewritten and "from 'brax/animator.js'" in rewritten


def _node(tmp_path: pathlib.Path, script: str, *args: str) -> str:
    (tmp_path / "hooks.mjs").write_text(
        "let imports = {};\n"
        "export async function initialize(data) { imports = data.imports; }\n"
        "export async function resolve(specifier, context, next) {\n"
        "  if (!Object.hasOwn(imports, specifier)) return next(specifier, context);\n"
        "  return {url: imports[specifier], shortCircuit: true};\n"
        "}\n"
    )
    (tmp_path / "main.mjs").write_text(script)
    done = subprocess.run(
        [NODE, str(tmp_path / "main.mjs"), *args], capture_output=True, text=True, timeout=60
    )
    assert done.returncode == 0, done.stderr
    return done.stdout


# Resolves bare names through an import map (JSON in argv[2]) as a browser would, then imports.
_WITH_MAP = """import {register} from 'node:module';
import {readFileSync} from 'node:fs';
const imports = JSON.parse(readFileSync(process.argv[2], 'utf8'));
register('./hooks.mjs', import.meta.url, {data: {imports}});
"""


@pytest.mark.skipif(NODE is None, reason="node is not installed")
def test_the_inlined_modules_link_and_run_in_node(page, tmp_path):
    """Every named import of Brax's viewer resolves to an export, and each module evaluates."""
    (tmp_path / "map.json").write_text(json.dumps(_import_map(page)))
    script = (
        _WITH_MAP
        + "const {Viewer} = await import('brax/viewer.js');\nconsole.log(typeof Viewer);\n"
    )
    assert _node(tmp_path, script, str(tmp_path / "map.json")).strip() == "function"


@pytest.mark.skipif(NODE is None, reason="node is not installed")
def test_the_page_script_inflates_the_system_and_labels_the_option(page, tmp_path):
    """The page's module script, run with a stand-in Viewer (a paused clip at step 2) and DOM,
    hands Brax's system to the viewer and labels step 2's option in its colour."""
    episode = json.loads(_script(page, 'type="application/json" id="episode"'))
    stub = """export class Viewer {
  constructor(element, system) {
    globalThis.shown = system;
    this.animator = {action: {time: 2.5 * system.opt.timestep}};
  }
}"""
    imports = {"brax/viewer.js": viewer.data_url(stub)}
    (tmp_path / "map.json").write_text(json.dumps(imports))
    (tmp_path / "episode.json").write_text(json.dumps(episode))
    (tmp_path / "page.mjs").write_text(_script(page, 'type="module"'))
    script = _WITH_MAP + (
        "const episode = readFileSync(process.argv[3], 'utf8');\n"
        "const label = {style: {}};\n"
        "const elements = {episode: {textContent: episode}, option: label};\n"
        "globalThis.document = {getElementById: (id) => elements[id] ?? {}};\n"
        "let frames = 0;\n"
        "globalThis.requestAnimationFrame = (f) => { if (++frames < 3) f(); };\n"
        "await import('./page.mjs');\n"
        "console.log(JSON.stringify({states: shown.states.x.length, label: label.textContent,"
        " colour: label.style.background}));\n"
    )
    out = json.loads(
        _node(tmp_path, script, str(tmp_path / "map.json"), str(tmp_path / "episode.json"))
    )
    option = episode["options"][2]
    assert out == {
        "states": STEPS,
        "label": f"step 2  option {option}",
        "colour": episode["colours"][option],
    }
