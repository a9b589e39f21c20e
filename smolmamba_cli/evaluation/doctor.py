"""`smva doctor`: is this machine fit to produce results comparable with the study's?

Four checks, each ok / warn / fail:
- versions: the pinned packages (stack.PINNED) are the installed ones;
- rendering: MuJoCo renders headless through EGL, else OSMesa (each probed in a fresh process, since
  the GL backend is chosen once per process), with the Debian packages to install when neither does;
- orientation: the agent-view image the policy receives is upright as in the training data, i.e. the
  table near the camera is at the bottom; judged on a settled scene from the depth map rendered with the
  image and sent through the same observation processing;
- physics: settled scenes match the shipped reference poses (sim_check).
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import time

import numpy as np

from ..errors import UserError
from . import sim_check, stack

# Debian packages for each headless backend (the Makefile's DEB_PACKAGES installs both).
GL_PACKAGES = {"egl": "libegl1 libegl-mesa0 libgl1-mesa-dri", "osmesa": "libosmesa6"}
# A scene whose agent view shows the table from above the front edge (used for the orientation check).
ORIENTATION_SCENE = ("libero_spatial", 5, 0)

_RENDER_PROBE = """
import mujoco, numpy as np
m = mujoco.MjModel.from_xml_string('<mujoco><worldbody><light pos="0 0 3"/>'
    '<geom type="box" size=".2 .2 .2" rgba="1 0 0 1"/></worldbody></mujoco>')
d = mujoco.MjData(m); mujoco.mj_forward(m, d)
r = mujoco.Renderer(m, 32, 32); r.update_scene(d); img = r.render()
assert img[..., 0].max() > 0, "blank image"
"""


@dataclasses.dataclass
class Check:
    name: str
    status: str  # ok | warn | fail
    detail: str
    data: dict = dataclasses.field(default_factory=dict)


def check_versions(found: dict[str, str | None] | None = None, pinned: dict[str, str] = stack.PINNED) -> Check:
    found = found if found is not None else stack.versions()
    bad = stack.mismatches(found, pinned)
    data = {"installed": found, "pinned": pinned}
    if not bad:
        return Check("versions", "ok", ", ".join(f"{p} {v}" for p, v in pinned.items()), data)
    parts = [f"{p} {have or 'not installed'} (pinned {want})" for p, (want, have) in bad.items()]
    return Check(
        "versions", "fail", "; ".join(parts) + ": install the pins with `pip install -c constraints.txt -e .`", data
    )


def probe_backend(backend: str, timeout: float = 60.0) -> str | None:
    """None if MuJoCo renders through `backend` in a fresh process, else the last line of its error."""
    env = {**os.environ, "MUJOCO_GL": backend, "PYOPENGL_PLATFORM": backend}
    try:
        r = subprocess.run(
            [sys.executable, "-c", _RENDER_PROBE], env=env, capture_output=True, text=True, timeout=timeout
        )
    except subprocess.TimeoutExpired:
        return f"timed out after {timeout:.0f} s"
    if r.returncode == 0:
        return None
    lines = [ln for ln in r.stderr.strip().splitlines() if ln.strip()]
    return lines[-1] if lines else f"exit code {r.returncode}"


def check_rendering(probe=probe_backend) -> Check:
    errors = {b: probe(b) for b in GL_PACKAGES}
    chosen = os.environ.get("MUJOCO_GL", "egl")
    working = [b for b, e in errors.items() if e is None]
    data = {"selected": chosen, "errors": errors}
    if not working:
        return Check(
            "rendering",
            "fail",
            "no headless rendering: EGL failed ({egl}), OSMesa failed ({osmesa}); "
            "install `apt-get install {pk}` (EGL) or `apt-get install {po}` (OSMesa)".format(
                pk=GL_PACKAGES["egl"], po=GL_PACKAGES["osmesa"], **errors
            ),
            data,
        )
    if chosen in working:
        return Check(
            "rendering",
            "ok",
            f"MUJOCO_GL={chosen} renders"
            + ("" if len(working) == len(errors) else f" ({', '.join(set(errors) - set(working))} does not)"),
            data,
        )
    return Check(
        "rendering",
        "warn",
        f"MUJOCO_GL={chosen} does not render ({errors.get(chosen, 'unknown backend')}); "
        f"set MUJOCO_GL={working[0]} PYOPENGL_PLATFORM={working[0]}",
        data,
    )


def agentview_depth_rows() -> tuple[float, float]:
    """Mean scene depth (metres) of the top and bottom quarter of the processed agent-view image."""
    from ..libero.env import make_env, policy_inputs, suite_tasks

    suite, task_id, k = ORIENTATION_SCENE
    task = suite_tasks(suite, [task_id])[0]
    env = make_env(task, camera_size=(128, 128))
    env.num_steps_wait = 0  # lerobot's settle steps render both cameras each; the orientation needs none
    try:
        obs = env.reset_to(k)
        sim = env._env.sim
        rgb, depth = sim.render(width=128, height=128, camera_name="agentview", depth=True)
        # The observation is sampled inside the last step, this render after it: a pixel may differ.
        if np.abs(rgb.astype(np.int16) - obs["pixels"]["image"]).mean() > 1.0:
            raise RuntimeError("the agent-view observation is not the renderer's image")
        metres = _depth_to_metres(sim, depth)
    finally:
        env.close()
    # The depth map takes the image's path through lerobot's processing (same shape, same turn).
    as_image = np.repeat((metres / metres.max() * 255).astype(np.uint8)[..., None], 3, axis=-1)
    obs["pixels"]["image"] = as_image
    obs["pixels"]["image2"] = as_image
    processed = policy_inputs([obs], task.language)["observation.images.image"][0, 0].numpy()
    scale = metres.max() / processed.max()
    h = processed.shape[0] // 4
    return float(processed[:h].mean() * scale), float(processed[-h:].mean() * scale)


def _depth_to_metres(sim, depth: np.ndarray) -> np.ndarray:
    extent = sim.model.stat.extent
    near, far = sim.model.vis.map.znear * extent, sim.model.vis.map.zfar * extent
    return near / (1.0 - depth * (1.0 - near / far))


def check_orientation() -> Check:
    top, bottom = agentview_depth_rows()
    data = {"top_depth_m": round(top, 3), "bottom_depth_m": round(bottom, 3)}
    if bottom < top:
        return Check(
            "orientation",
            "ok",
            f"processed agent view upright: table near the camera at the bottom "
            f"(depth {bottom:.2f} m bottom vs {top:.2f} m top)",
            data,
        )
    return Check(
        "orientation",
        "fail",
        f"processed agent view is upside down (depth {bottom:.2f} m at the bottom, "
        f"{top:.2f} m at the top): the policy would see images flipped unlike its training data",
        data,
    )


def check_physics(
    full: bool, reference=None, tol_mm: float = sim_check.TOL_MM, tol_deg: float = sim_check.TOL_DEG, progress=None
) -> Check:
    ref = reference if reference is not None else sim_check.load_reference()[0]
    scenes = sim_check.scenes_to_settle(full)
    measured = sim_check.measure(scenes, progress)
    drifts = sim_check.compare(ref, measured, tol_mm, tol_deg)
    n = sum(len(ks) for _, ks in scenes)
    data = {"scenes": n, "tol_mm": tol_mm, "tol_deg": tol_deg, "drifts": [dataclasses.asdict(d) for d in drifts]}
    if not drifts:
        return Check(
            "physics", "ok", f"{n} settled scene(s) match the reference within {tol_mm:g} mm / {tol_deg:g} deg", data
        )
    return Check("physics", "fail", f"{len(drifted_tasks(drifts))} task(s) drift: " + summarize(drifts), data)


def drifted_tasks(drifts: list[sim_check.Drift]) -> dict[tuple[str, int], sim_check.Drift]:
    """The worst drift of each drifting task (a body that could not be compared counts as the worst)."""
    worst: dict[tuple[str, int], sim_check.Drift] = {}
    for d in drifts:
        key, cur = (d.suite, d.task_id), worst.get((d.suite, d.task_id))
        if cur is None or (not cur.problem and (d.problem or d.mm > cur.mm)):
            worst[key] = d
    return worst


def summarize(drifts: list[sim_check.Drift]) -> str:
    """'libero_spatial 5 (akita_black_bowl_1_main 48.2 mm), ...': each drifting task by its worst object."""
    parts = []
    for (suite, task_id), d in sorted(drifted_tasks(drifts).items()):
        amount = d.problem or f"{d.mm:.1f} mm, {d.deg:.1f} deg"
        parts.append(f"{suite} {task_id} (init {d.init_state}: {d.body} {amount})")
    return ", ".join(parts)


CHECKS = ("versions", "rendering", "orientation", "physics")


def run(
    full: bool = True,
    reference=None,
    tol_mm: float = sim_check.TOL_MM,
    tol_deg: float = sim_check.TOL_DEG,
    progress=None,
    only: tuple[str, ...] = CHECKS,
) -> dict:
    """The checks named in `only`; a JSON-ready report with ok = no check failed. `reference`: a pose
    table's path."""
    unknown = sorted(set(only) - set(CHECKS))
    if unknown:
        raise UserError(f"unknown check(s) {', '.join(unknown)} (choose from {', '.join(CHECKS)})")
    t0 = time.monotonic()
    ref = sim_check.load_reference(reference or sim_check.REFERENCE_PATH)[0]  # a bad table fails first
    fns = {
        "versions": check_versions,
        "rendering": check_rendering,
        "orientation": check_orientation,
        "physics": lambda: check_physics(full, ref, tol_mm, tol_deg, progress),
    }
    return report({name: fns[name] for name in CHECKS if name in only}, "full" if full else "quick", t0)


def report(fns: dict, mode: str, t0: float) -> dict:
    """Run the checks `fns` (name -> function giving a Check) in order: a JSON-ready report with ok = no check
    failed, each check's seconds and the total since `t0`."""
    checks, timings = [], {}
    for name, fn in fns.items():
        t = time.monotonic()
        checks.append(fn())
        timings[name] = round(time.monotonic() - t, 1)
    return {
        "ok": all(c.status != "fail" for c in checks),
        "mode": mode,
        "fingerprint": stack.fingerprint(),
        "checks": [dataclasses.asdict(c) for c in checks],
        "seconds": {**timings, "total": round(time.monotonic() - t0, 1)},
    }
