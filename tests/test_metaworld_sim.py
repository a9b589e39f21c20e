"""Meta-World in the real simulator: lerobot's env, the scripted expert, and a sweep of tiny B0 and M1."""

import numpy as np
import pytest
from helpers.metaworld import metaworld_b0_m1  # noqa: F401 - the fixture

from smolmamba_cli import benchmarks
from smolmamba_cli.metaworld import env as mw_env

pytestmark = pytest.mark.sim


@pytest.fixture(scope="module")
def button_env():
    (task,) = benchmarks.suite_tasks("metaworld_easy", [0])
    env = benchmarks.make_env(task, (64, 64))
    yield env
    env.close()


def test_a_seed_sets_the_scene(button_env):
    a = button_env.reset_to(0, seed=11)
    b = button_env.reset_to(1, seed=11)
    c = button_env.reset_to(0, seed=12)
    assert a["pixels"].shape == (*mw_env.RENDERED_SIZE, 3)
    assert np.array_equal(a["agent_pos"], b["agent_pos"]) and np.array_equal(a["pixels"], b["pixels"])
    assert not np.array_equal(a["pixels"], c["pixels"])


def test_skipped_renders_change_nothing_but_the_image(button_env):
    def run(render: bool):
        button_env.reset_to(0, seed=3)
        out = []
        for _ in range(5):
            action = button_env.expert_policy.get_action(button_env._env._get_obs())
            with benchmarks.camera_renders(render):
                obs, *_ = button_env.step(action)
            out.append(obs)
        return out

    rendered, blank = run(True), run(False)
    assert [o["agent_pos"].tolist() for o in rendered] == [o["agent_pos"].tolist() for o in blank]
    assert rendered[-1]["pixels"].any() and not blank[-1]["pixels"].any()


def test_policy_inputs_are_lerobots(button_env):
    obs = button_env.reset_to(0, seed=0)
    batch = benchmarks.policy_inputs([obs, obs], "press")
    assert tuple(batch["observation.image"].shape) == (2, 3, 480, 480)
    assert tuple(batch["observation.state"].shape) == (2, 4) and batch["task"] == ["press", "press"]


@pytest.mark.slow
def test_sweep_of_both_tiny_models_at_two_horizons(tmp_path, metaworld_b0_m1):  # noqa: F811
    from smolmamba_cli.evaluation.spec import SweepSpec
    from smolmamba_cli.evaluation.sweep import run_sweep
    from smolmamba_cli.results.store import Store

    store = Store(tmp_path / "r.db")
    spec = SweepSpec(
        checkpoints=metaworld_b0_m1,
        suites=["metaworld_easy"],
        task_ids=[0],
        horizons=[1, 3],
        trials=2,
        max_steps=4,
    )
    summary = run_sweep(store, spec)
    assert (summary.ran, summary.errors) == (8, 0)
    rows = store.records()
    assert {(r.model, r.horizon, r.init_state) for r in rows} == {
        (m, n, k) for m in ("B0", "M1") for n in (1, 3) for k in (0, 1)
    }
    assert all(r.steps == 4 and r.suite == "metaworld_easy" and r.task_name == "button-press-v3" for r in rows)
    # Common random numbers: every model sees the same scene at each key, two trials see two scenes.
    scene = {(r.model, r.horizon, r.init_state): r.obs_hash for r in rows}
    assert all(scene["B0", n, k] == scene["M1", n, k] == scene["B0", 1, k] for n in (1, 3) for k in (0, 1))
    assert scene["B0", 1, 0] != scene["B0", 1, 1]
    assert {(r.horizon, r.policy_calls) for r in rows} == {(1, 4), (3, 2)}
    protocols = store.protocol_fields()
    for fields in [protocols[pid] for pid in {r.protocol_id for r in rows}]:
        assert fields["camera_size"] == "480x480 corner2" and fields["settle_steps"] == 0
        assert fields["versions"]["metaworld"] == "3.0.0" and fields["max_steps"] == {"metaworld_easy": 4}
