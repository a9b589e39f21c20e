"""`smva robot import`: lerobot-rollout-shaped episodic datasets of two models (written with lerobot's own
LeRobotDataset, robot smva_mock, as lerobot-rollout's episodic strategy writes them), labelled by an operator,
stored as rollouts that `smva stats --paired` and `--sequential` compare; bad input is one line and stores
nothing."""

import json

import numpy as np
import pytest
from helpers.cli import smva
from typer.testing import CliRunner

from smolmamba_cli.cli import app
from smolmamba_cli.results.store import Store

TASK = "Pick up the cube"
SUITE = "robot:pick-up-the-cube"
EPISODES = 18  # enough discordant pairs for the e-process to decide


def rollout_dataset(root, episodes: int = EPISODES, task: str = TASK):
    from lerobot.datasets import LeRobotDataset

    features = {
        "action": {"dtype": "float32", "shape": (6,), "names": [f"j{i}.pos" for i in range(6)]},
        "observation.state": {"dtype": "float32", "shape": (6,), "names": [f"j{i}.pos" for i in range(6)]},
        "observation.images.front": {"dtype": "image", "shape": (8, 12, 3), "names": ["height", "width", "channels"]},
    }
    ds = LeRobotDataset.create("local/rollout_ab", fps=10, features=features, root=root, robot_type="smva_mock")
    for e in range(episodes):
        for _ in range(3 + e % 2):
            ds.add_frame(
                {
                    "action": np.zeros(6, np.float32),
                    "observation.state": np.zeros(6, np.float32),
                    "observation.images.front": np.zeros((8, 12, 3), np.uint8),
                    "task": task,
                }
            )
        ds.save_episode()
    ds.finalize()
    return root


@pytest.fixture(scope="module")
def datasets(tmp_path_factory):
    root = tmp_path_factory.mktemp("robot_import")
    return rollout_dataset(root / "b0"), rollout_dataset(root / "m1")


def labels(path, successes):
    path.write_text("episode,success\n" + "".join(f"{e},{int(s)}\n" for e, s in enumerate(successes)))
    return path


def import_args(dataset, model, db, *more):
    return ["robot", "import", str(dataset), "--model", model, "--trial", "0", "--horizon", "10", "--db", str(db)] + [
        *more
    ]


def test_two_models_imported_with_labels_are_compared_paired_and_sequentially(datasets, tmp_path):
    db = tmp_path / "r.db"
    b0, m1 = datasets
    r = smva(*import_args(b0, "B0", db, "--labels", str(labels(tmp_path / "b0.csv", [False] * EPISODES))))
    assert r.returncode == 0, r.stderr
    assert f"imported {EPISODES} rollouts of B0 seed 0" in r.stdout and "(0 successes)" in r.stdout
    wins = [True] * (EPISODES - 1) + [False]
    r = smva(*import_args(m1, "M1", db, "--labels", str(labels(tmp_path / "m1.csv", wins)), "--latency-ms", "41.5"))
    assert r.returncode == 0, r.stderr
    with Store(db, read_only=True) as store:
        records = store.records()
        (protocol,) = [p for p in store.protocol_fields().values() if p is not None]
    assert {r.suite for r in records} == {SUITE} and {r.task_name for r in records} == {TASK}
    m1_records = sorted((r for r in records if r.model == "M1"), key=lambda r: r.trial)
    assert [r.success for r in m1_records] == wins and [r.steps for r in m1_records[:2]] == [3, 4]
    assert m1_records[0].latency_ms_p50 == 41.5 and m1_records[0].execution == "sync"
    assert protocol["robot"] == {"type": "smva_mock", "fps": 10, "cameras": {"observation.images.front": "8x12"},
                                 "inference": "sync"}  # fmt: skip

    pair = ["--baseline", "B0", "--candidate", "M1", "--suites", SUITE, "--db", str(db), "--json"]
    r = smva("stats", "--paired", *pair)
    assert r.returncode == 0, r.stderr
    mcnemar = json.loads(r.stdout)["mcnemar"]["10"]  # trial k of B0 against trial k of M1
    assert (mcnemar["b"], mcnemar["c"], mcnemar["n_pairs"]) == (0, EPISODES - 1, EPISODES), mcnemar
    r = smva("stats", "--sequential", *pair)
    assert r.returncode == 0, r.stderr
    sequential = json.loads(r.stdout)["sequential"]["10"]
    # M1 better: the e-process decides for it before the last trial, where the A/B would have stopped; every
    # round up to then was one discordant pair won by M1.
    assert sequential["decision"] == "candidate" and sequential["round"] < EPISODES, sequential
    last = sequential["path"][-1]
    assert sequential["rounds"] == EPISODES and (last["round"], last["b"], last["c"]) == (
        sequential["round"],
        0,
        sequential["round"],
    )


def test_the_prompt_asks_for_each_episode(datasets, tmp_path):
    db = tmp_path / "p.db"
    answers = "y\n" + "n\n" * (EPISODES - 1)
    result = CliRunner().invoke(app, import_args(datasets[0], "B0", db, "--prompt"), input=answers)
    assert result.exit_code == 0, result.output
    assert result.output.count("success?") == EPISODES
    with Store(db, read_only=True) as store:
        assert sorted((r.trial, r.success) for r in store.records())[:2] == [(0, True), (1, False)]


@pytest.mark.parametrize(
    "rows, message",
    [
        (f"episode,success\n0,1\n{EPISODES},1\n", f"line 3: no episode '{EPISODES}'"),
        ("episode,success\n0,2\n", "line 2: success must be 0 or 1, got '2'"),
        (
            "episode,success\n" + "".join(f"{e},1\n" for e in range(EPISODES - 1)),
            f"no label for episode(s) {EPISODES - 1}",
        ),
    ],
)
def test_a_bad_label_file_is_one_line_and_stores_nothing(datasets, tmp_path, rows, message):
    db = tmp_path / "bad.db"
    (tmp_path / "l.csv").write_text(rows)
    r = smva(*import_args(datasets[0], "B0", db, "--labels", str(tmp_path / "l.csv")))
    assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1 and message in r.stderr, r.stderr
    assert not db.exists()


def test_a_missing_dataset_or_a_stored_trial_is_one_line(datasets, tmp_path):
    db = tmp_path / "d.db"
    r = smva(*import_args(tmp_path / "nowhere", "B0", db, "--prompt"))
    assert r.returncode == 2 and "no LeRobotDataset at" in r.stderr and len(r.stderr.strip().splitlines()) == 1
    good = str(labels(tmp_path / "ok.csv", [True] * EPISODES))
    assert smva(*import_args(datasets[0], "B0", db, "--labels", good)).returncode == 0
    r = smva(*import_args(datasets[0], "B0", db, "--labels", good))
    assert r.returncode == 2 and "trial 0 of robot:pick-up-the-cube is already in the database" in r.stderr, r.stderr
    with Store(db, read_only=True) as store:
        assert len(store.records()) == EPISODES
