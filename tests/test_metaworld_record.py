"""`smva record --benchmark metaworld` in the real simulator: the scripted expert's successful episodes
as a LeRobotDataset, and that dataset training tiny B0 and M1 through `smva train`, then `smva eval`."""

import json
import sys

import numpy as np
import pytest

from smolmamba_cli import benchmarks
from smolmamba_cli.data import metaworld_demos

pytestmark = pytest.mark.sim

CAP = 100  # button-press's expert succeeds in 55-72 steps


def smva(monkeypatch, capsys, *argv) -> tuple[int, str, str]:
    from smolmamba_cli.cli import main

    monkeypatch.setattr(sys, "argv", ["smva", *map(str, argv)])
    code = 0
    try:
        main()
    except SystemExit as exc:
        code = exc.code
    out, err = capsys.readouterr()
    return code, out, err


@pytest.fixture(scope="module")
def demos(tmp_path_factory):
    """2 episodes of button-press at 64x64, recorded once for the module through the command."""
    from typer.testing import CliRunner

    from smolmamba_cli.cli import app

    root = tmp_path_factory.mktemp("mw-demos") / "ds"
    args = ["record", "--benchmark", "metaworld", "--tasks", "button-press", "--episodes", "2", "--seed", "3"]
    result = CliRunner().invoke(app, [*args, "--max-steps", str(CAP), "--image-size", "64", "--out", str(root)])
    assert result.exit_code == 0, result.output
    return root, result.output


def test_the_dataset_holds_the_expert_s_successes(demos):
    from lerobot.datasets import LeRobotDataset

    root, output = demos
    assert "kept 2 of 2 episodes" in output
    note = json.loads((root / "meta" / "smva_record.json").read_text())
    assert note["rendered_size"] == [480, 480] and note["stored_size"] == [64, 64] and note["camera"] == "corner2"
    assert note["episodes_kept"] == note["episodes_run"] == {"button-press-v3": 2}
    ds = LeRobotDataset("local/ds", root=root, return_uint8=True)
    assert ds.meta.total_episodes == 2 and ds.fps == 80
    shapes = {k: tuple(f["shape"]) for k, f in ds.meta.features.items() if k.startswith(("obs", "act"))}
    assert shapes == {"observation.image": (64, 64, 3), "observation.state": (4,), "action": (4,)}
    (task,) = benchmarks.suite_tasks("metaworld_easy", [0])
    assert list(ds.meta.tasks.index) == [task.language]
    # Replayed in the simulator from its scene, each episode's actions succeed at its last step, not before:
    # the dataset holds the expert's own successful episodes, ended at their success.
    env = benchmarks.make_env(task, None)
    try:
        for e in range(2):
            index = ds.meta.episodes[e]
            frames = [ds[i] for i in range(index["dataset_from_index"], index["dataset_to_index"])]
            obs = env.reset_to(0, seed=metaworld_demos.episode_seed(3, task.name, e))
            assert np.allclose(frames[0]["observation.state"].numpy(), obs["agent_pos"])
            with benchmarks.camera_renders(False):
                successes = [env.step(f["action"].numpy())[4]["is_success"] for f in frames]
            assert successes[-1] and not any(successes[:-1]) and len(frames) <= CAP
    finally:
        env.close()


def test_failed_episodes_are_dropped(tmp_path, monkeypatch, capsys):
    args = ["--tasks", "button-press", "--episodes", "1", "--max-steps", "5"]
    code, _, err = smva(monkeypatch, capsys, "record", *args, "--out", tmp_path / "ds")
    assert code == 2 and err.strip() == "error: no expert episode succeeded in 5 steps (0 kept of 1)"
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    "args, message",
    [
        (["--tasks", "button-pres"], "unknown Meta-World task 'button-pres'"),
        (["--tasks", "button-press", "--benchmark", "libero"], "only metaworld has scripted experts"),
        (["--tasks", "button-press", "--episodes", "0"], "--episodes must be at least 1 (got 0)"),
        (["--tasks", " , "], "--tasks names no Meta-World task"),
    ],
)
def test_bad_input_is_one_line(tmp_path, monkeypatch, capsys, args, message):
    code, _, err = smva(monkeypatch, capsys, "record", *args, "--out", tmp_path / "ds")
    assert code == 2 and message in err and len(err.strip().splitlines()) == 1 and list(tmp_path.iterdir()) == []


def test_tasks_by_name_or_suite():
    assert [t.name for t in metaworld_demos.parse_tasks("drawer-close-v3,button-press")] == [
        "drawer-close-v3",
        "button-press-v3",
    ]
    hard = metaworld_demos.parse_tasks("metaworld_hard")
    assert len(hard) == 6 and {t.suite for t in hard} == {"metaworld_hard"}


@pytest.mark.slow
def test_b0_and_m1_train_on_the_demos_and_evaluate(demos, tmp_path, monkeypatch, capsys):
    from smolmamba_cli.results.store import Store

    root, _ = demos
    db = tmp_path / "r.db"
    checkpoints = []
    for mixer in ("attention", "mamba"):
        out = tmp_path / mixer
        args = ["--mixer", mixer, "--seed", "0", "--preset", "tiny", "--steps", "2", "--batch-size", "2"]
        code, _, err = smva(monkeypatch, capsys, "train", *args, "--dataset", root, "--output", out, "--db", db)
        assert code == 0, err
        checkpoints.append(next(p for p in out.rglob("config.json") if "pretrained" in str(p)).parent)
    from smolmamba_cli import experts

    policy = experts.load_pretrained(checkpoints[1], "cpu")[0]
    assert set(policy.config.image_features) == {"observation.image"}
    assert policy.config.robot_state_feature.shape == (4,) and policy.config.action_feature.shape == (4,)
    args = ["--suite", "metaworld_easy", "--tasks", "0", "--trials", "1", "--max-steps", "3", "--horizon", "1"]
    code, _, err = smva(monkeypatch, capsys, "eval", "--checkpoint", checkpoints[1], *args, "--db", db)
    assert code == 0, err
    (row,) = Store(db).records()
    assert (row.model, row.suite, row.task_name, row.steps) == ("M1", "metaworld_easy", "button-press-v3", 3)
