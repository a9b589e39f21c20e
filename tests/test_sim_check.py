"""The physics check's plumbing without a simulator: which scenes it settles, how a fake physics env's poses
are collected (and the env closed, also when settling fails), and the reference table's round trip and
refusals. test_doctor checks the comparison itself and the real settle."""

import json

import pytest

from smolmamba_cli.errors import UserError
from smolmamba_cli.evaluation import sim_check
from smolmamba_cli.evaluation.settle import Pose
from smolmamba_cli.libero.env import SETTLE_STEPS
from smolmamba_cli.libero.suites import BASE_SUITES, Task, suite_info


def test_the_quick_check_settles_the_scenes_that_moved_and_the_full_one_every_base_task():
    quick = sim_check.scenes_to_settle(full=False)
    assert [(t.suite, t.task_id, ks) for t, ks in quick] == [(s, i, [k]) for s, i, k in sim_check.QUICK_SCENES]
    assert all(t.name for t, _ in quick)  # the benchmark's tasks, not bare keys
    full = sim_check.scenes_to_settle(full=True)
    assert [(t.suite, t.task_id) for t, _ in full] == [
        (s, i) for s in BASE_SUITES for i in range(suite_info(s).n_tasks)
    ]
    assert all(ks == list(range(10)) for _, ks in full)


class FakePhysics:
    """PhysicsEnv's interface: settle(k) gives poses that name the task and init state."""

    opened: list = []
    closed: list = []

    def __init__(self, task):
        self.task = task
        FakePhysics.opened.append(task)

    def settle(self, k):
        if k < 0:
            raise RuntimeError("no such init state")
        return {"bowl": Pose((float(self.task.task_id), float(k), 0.9), (1.0, 0.0, 0.0, 0.0))}

    def close(self):
        FakePhysics.closed.append(self.task)


def test_measure_settles_each_init_state_in_one_env_per_task(monkeypatch):
    monkeypatch.setattr(sim_check, "PhysicsEnv", FakePhysics)
    monkeypatch.setattr(FakePhysics, "opened", [])
    monkeypatch.setattr(FakePhysics, "closed", [])
    a, b, c = Task("libero_goal", 3), Task("libero_goal", 4), Task("libero_10", 0)
    seen = []
    out = sim_check.measure([(a, [0, 2]), (b, [1]), (c, [5])], progress=lambda *args: seen.append(args))
    bowl = lambda t, k: {"bowl": Pose((float(t), float(k), 0.9), (1.0, 0.0, 0.0, 0.0))}  # noqa: E731
    assert out == {
        "libero_goal": {3: {0: bowl(3, 0), 2: bowl(3, 2)}, 4: {1: bowl(4, 1)}},
        "libero_10": {0: {5: bowl(0, 5)}},
    }
    assert seen == [(a, 0, 2), (a, 2, 2), (b, 1, 1), (c, 5, 1)]
    assert FakePhysics.opened == [a, b, c] and FakePhysics.closed == [a, b, c]
    assert sim_check.measure([(a, [0])]) == {"libero_goal": {3: {0: bowl(3, 0)}}}  # no progress callback
    with pytest.raises(RuntimeError):
        sim_check.measure([(b, [-1])])
    assert FakePhysics.closed[-1] == b  # closed although settling failed


def _table() -> sim_check.Scenes:
    return {
        "libero_goal": {
            3: {
                2: {
                    "plate": Pose((0.1234567891, -0.05, 0.91), (0.5, 0.5, -0.5, 0.5)),
                    "bowl": Pose((0.2, 0.3, 0.9), (1.0, 0.0, 0.0, 0.0)),
                },
                0: {"bowl": Pose((0.0, 0.0, 0.9), (0.0, 1.0, 0.0, 0.0))},
            },
        },
        "libero_10": {0: {0: {"bottle": Pose((1.0, 2.0, 3.0), (0.0, 0.0, 1.0, 0.0))}}},
    }


def test_the_reference_table_rounds_to_micrometres_sorts_and_reads_back(tmp_path):
    doc = sim_check.to_json(_table())
    # Keys as text, init states and bodies sorted, each pose as position then quaternion, to 1e-6.
    assert doc["libero_goal"] == {
        "3": {
            "0": {"bowl": [0.0, 0.0, 0.9, 0.0, 1.0, 0.0, 0.0]},
            "2": {
                "bowl": [0.2, 0.3, 0.9, 1.0, 0.0, 0.0, 0.0],
                "plate": [0.123457, -0.05, 0.91, 0.5, 0.5, -0.5, 0.5],
            },
        }
    }
    assert list(doc["libero_goal"]["3"]) == ["0", "2"] and list(doc["libero_goal"]["3"]["2"]) == ["bowl", "plate"]
    back = sim_check.from_json(json.loads(json.dumps(doc)))
    assert back["libero_goal"][3][2]["plate"] == Pose((0.123457, -0.05, 0.91), (0.5, 0.5, -0.5, 0.5))
    assert back["libero_10"] == _table()["libero_10"]
    path = tmp_path / "ref.json"
    stack = {"mujoco": "3.3.2"}
    document = sim_check.reference_document(_table(), stack)
    assert {k: v for k, v in document.items() if k != "scenes"} == {
        "format": sim_check.REFERENCE_FORMAT,
        "stack": stack,
        "settle_steps": SETTLE_STEPS,
        "scene_seed": "sha256('suite/task/init_state')[:4], little-endian",
    }
    path.write_text(json.dumps(document))
    scenes, meta = sim_check.load_reference(path)
    assert scenes == sim_check.from_json(doc) | {"libero_10": _table()["libero_10"]}
    assert meta == {k: v for k, v in document.items() if k != "scenes"}


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"format": sim_check.REFERENCE_FORMAT + 1}, "is a reference table of another format or settle protocol"),
        ({"settle_steps": SETTLE_STEPS + 1}, "is a reference table of another format or settle protocol"),
        ({"format": None}, "is a reference table of another format or settle protocol"),
    ],
)
def test_a_reference_of_another_format_or_settle_protocol_is_refused(tmp_path, change, message):
    path = tmp_path / "ref.json"
    path.write_text(json.dumps(sim_check.reference_document(_table(), {}) | change))
    with pytest.raises(UserError) as e:
        sim_check.load_reference(path)
    assert str(e.value) == f"{path} {message}"


def test_a_missing_or_broken_reference_is_refused_in_one_line(tmp_path):
    with pytest.raises(UserError) as e:
        sim_check.load_reference(tmp_path / "none.json")
    assert str(e.value) == f"no reference pose table at {tmp_path / 'none.json'}"
    (tmp_path / "bad.json").write_text("{")
    with pytest.raises(UserError) as e:
        sim_check.load_reference(tmp_path / "bad.json")
    assert str(e.value).startswith(f"{tmp_path / 'bad.json'} is not valid JSON (Expecting")


def test_a_measured_scene_the_reference_lacks_is_refused():
    with pytest.raises(UserError) as e:
        sim_check.compare(_table(), {"libero_goal": {3: {7: {}}}})
    assert str(e.value) == "the reference table has no libero_goal task 3 init state 7"
    for measured in ({"libero_goal": {5: {2: {}}}}, {"libero_object": {3: {2: {}}}}):
        with pytest.raises(UserError, match="the reference table has no"):
            sim_check.compare(_table(), measured)


def test_a_move_of_exactly_the_tolerance_passes_and_one_past_it_drifts():
    ref = _table()
    moved = {"libero_10": {0: {0: {"bottle": Pose((1.0, 2.003, 3.0), (0.0, 0.0, 1.0, 0.0))}}}}
    (d,) = sim_check.compare(ref, moved)
    assert d.mm == pytest.approx(3.0) and d.deg == 0.0
    assert sim_check.compare(ref, moved, tol_mm=d.mm) == []  # at the tolerance: within it
    assert sim_check.compare(ref, moved, tol_mm=d.mm * (1 - 1e-9)) == [d]
    turned = {"libero_10": {0: {0: {"bottle": Pose((1.0, 2.0, 3.0), (0.0, 0.0, 0.6, 0.8))}}}}
    (t,) = sim_check.compare(ref, turned)
    assert t.mm == 0.0 and sim_check.compare(ref, turned, tol_deg=t.deg) == []
    assert sim_check.compare(ref, turned, tol_mm=0.0, tol_deg=t.deg * (1 - 1e-9)) == [t]


def test_a_body_on_one_side_only_and_two_bad_poses_are_named():
    ref = _table()
    nan = Pose((float("nan"), 0.0, 0.0), (1.0, 0.0, 0.0, 0.0))
    measured = {"libero_10": {0: {0: {"bottle": nan, "lid": nan}}}}
    broken = {"libero_10": {0: {0: {"bottle": nan}}}}
    drifts = sim_check.compare(broken, measured)
    assert [(d.body, d.mm, d.deg, d.problem) for d in drifts] == [
        ("bottle", None, None, "settled pose not finite, reference pose not finite"),
        ("lid", None, None, "missing"),
    ]
    assert [(d.body, d.problem) for d in sim_check.compare(ref, {"libero_10": {0: {0: {}}}})] == [("bottle", "missing")]
