"""The protocol record: fingerprints, get-or-create, and exports that carry protocols into another database."""

import dataclasses
import hashlib
import json

import pytest
from helpers.records import make_records

from smolmamba_cli.results.csvio import export_records, import_csv
from smolmamba_cli.results.protocols import (
    LATER_FIELDS,
    LATER_VERSIONS,
    PROTOCOL_FIELDS,
    canonical_json,
    describe_differences,
    fingerprint,
    with_later_fields,
)
from smolmamba_cli.results.store import Store, StoreError


def protocol(**changes) -> dict:
    base = {
        "versions": {"mujoco": "3.3.2", "torch": "2.7.1"},
        "max_steps": {"libero_goal": 300},
        "settle_steps": 10,
        "camera_size": "256x256",
        "policy_dtype": "float32",
        "precision": "fp32",
        "device": "cpu",
        "noise_scheme": "crn-v1",
        "noise_seed": 0,
        "sim_check": "not-checked",
    }
    return base | changes


def test_fingerprint_is_canonical_and_fields_are_checked():
    a = protocol()
    b = dict(reversed(list(a.items()))) | {"versions": {"torch": "2.7.1", "mujoco": "3.3.2"}}
    assert fingerprint(a) == fingerprint(b) != fingerprint(protocol(noise_seed=1))
    unset = {"batching", "rtc", "robot"}  # later fields this protocol leaves out (LATER_FIELDS)
    assert len(fingerprint(a)) == 64 and set(json.loads(canonical_json(a))) == set(PROTOCOL_FIELDS) - unset
    with pytest.raises(ValueError, match="missing"):
        fingerprint({"versions": {}})


def test_a_later_field_keeps_the_fingerprints_stored_before_it():
    """Protocols stored before `device` existed (migration 0006) keep their fingerprints: an unset later
    field is left out of the canonical JSON, and a set one makes another protocol."""
    before_0006 = {f: v for f, v in protocol().items() if f not in LATER_FIELDS}
    old_json = json.dumps(before_0006, sort_keys=True, separators=(",", ":"))
    assert canonical_json(protocol(device=None)) == old_json
    assert fingerprint(protocol(device=None)) != fingerprint(protocol()) != fingerprint(protocol(device="cuda (X)"))
    assert describe_differences(protocol(device=None), protocol()) == "device (None vs cpu)"


def test_differences_name_nested_keys():
    other = protocol(versions={"mujoco": "3.17.0", "torch": "2.7.1"}, noise_seed=3)
    assert describe_differences(protocol(), other) == "versions.mujoco (3.3.2 vs 3.17.0), noise_seed (0 vs 3)"
    # A package only one side lists is a difference (unlike a suite's step limit): installed or not.
    more = protocol(versions={"mujoco": "3.3.2", "torch": "2.7.1", "triton": "3.6.0"})
    fewer = protocol(versions={"torch": "2.7.1"})
    assert describe_differences(protocol(), more) == "versions.triton (None vs 3.6.0)"
    assert describe_differences(more, fewer) == "versions.mujoco (3.3.2 vs None), versions.triton (3.6.0 vs None)"
    assert (
        describe_differences(protocol(), protocol(versions={"mujoco": "3.3.2", "torch": "2.7.1", "numpy": None})) == ""
    )
    assert describe_differences(protocol(), None) == "protocol (recorded vs unknown)"
    assert describe_differences(None, None) == ""
    assert describe_differences(protocol(), protocol()) == ""
    # Step limits of suites only one side evaluated do not conflict; a shared suite's do.
    assert describe_differences(protocol(), protocol(max_steps={"libero_10": 520})) == ""
    assert (
        describe_differences(protocol(), protocol(max_steps={"libero_goal": 20})) == "max_steps.libero_goal (300 vs 20)"
    )


def stored_fingerprint(fields: dict) -> str:
    """The fingerprint as protocols were stored so far: sha256 of the fields' JSON, an unset later field
    left out."""
    kept = {f: v for f, v in fields.items() if f not in LATER_FIELDS or v is not None}
    return hashlib.sha256(json.dumps(kept, sort_keys=True, separators=(",", ":")).encode()).hexdigest()


def test_absent_and_null_later_versions_are_one_protocol(tmp_path):
    """triton and mamba-ssm, recorded since migration 0006 with the device: a protocol that lacks them and
    one that records them as null (not installed) are one protocol, and each kind keeps the fingerprint it
    was stored with."""
    lacking = {"mujoco": "3.3.2", "torch": "2.7.1"}
    nulls = lacking | dict.fromkeys(LATER_VERSIONS)
    before = [protocol(device=None, versions=v) for v in (lacking, nulls)]
    since = [protocol(versions=v) for v in (nulls, lacking)]
    assert fingerprint(before[0]) == fingerprint(before[1]) == stored_fingerprint(before[0])
    assert fingerprint(since[0]) == fingerprint(since[1]) == stored_fingerprint(since[0])
    installed = protocol(versions=nulls | {"triton": "3.6.0"})
    assert fingerprint(installed) == stored_fingerprint(installed) != fingerprint(since[0])
    assert describe_differences(*before) == describe_differences(*since) == ""
    store = Store(tmp_path / "p.db")
    pid = store.ensure_protocol(since[0])
    assert store.ensure_protocol(since[1]) == pid  # one row of `smva protocols`
    assert store.ensure_protocol(installed) != pid


def test_the_gate_says_what_it_checked_and_pools_with_its_former_pass():
    from smolmamba_cli.evaluation.sim_gate import PASS

    assert PASS == "pass (base suites, free bodies)"
    versions = {"mujoco": "3.3.2", "torch": "2.7.1", "triton": "3.6.0", "mamba-ssm": None}
    former, now = protocol(versions=versions, sim_check="pass"), protocol(versions=versions, sim_check=PASS)
    assert fingerprint(now) == fingerprint(former) == stored_fingerprint(former)
    assert describe_differences(former, now) == ""
    drift = protocol(versions=versions, sim_check="drift allowed: libero_10 0")
    assert describe_differences(now, drift) == f"sim_check ({PASS} vs drift allowed: libero_10 0)"
    assert describe_differences(former, drift) == "sim_check (pass vs drift allowed: libero_10 0)"


def test_the_example_database_keeps_its_fingerprints():
    from pathlib import Path

    store = Store(Path(__file__).resolve().parents[1] / "results.db.example", read_only=True)
    fields = store.protocol_fields()
    stored = {p.id: p.fingerprint for p in store.protocols() if fields[p.id] is not None}
    assert stored == {pid: fingerprint(fields[pid]) for pid in stored}
    assert stored == {2: "c8b7381d65aff6a3102d58904db4a70deff43941ca2233f67e4723cd1df34ff0"}


def test_ensure_protocol_is_get_or_create(tmp_path):
    store = Store(tmp_path / "p.db")
    pid = store.ensure_protocol(protocol())
    assert store.ensure_protocol(protocol()) == pid
    assert store.ensure_protocol(protocol(max_steps={"libero_goal": 20})) not in (pid, store.unknown_protocol_id())
    assert store.protocol_fields()[pid] == with_later_fields(protocol())
    assert store.protocol_fields()[store.unknown_protocol_id()] is None


def test_an_export_carries_its_protocol_into_a_new_database(tmp_path):
    src = Store(tmp_path / "a.db")
    src.ensure_protocol(protocol(noise_seed=99))  # takes an id, so that ids differ between the databases
    pid = src.ensure_protocol(protocol())
    src.add_records([dataclasses.replace(r, protocol_id=pid) for r in make_records(trials=(0,))])
    src.add_records(make_records(trials=(1,)))  # unknown protocol
    out = tmp_path / "x.csv"
    export_records(src.records(), "csv", out, src.protocol_fields())
    header = out.read_text().splitlines()[0].split(",")
    assert header[-2:] == ["protocol_id", "protocol"]

    dst = Store(tmp_path / "b.db")
    assert import_csv(dst, out) == 4
    (new_pid,) = [p.id for p in dst.protocols() if p.fingerprint == fingerprint(protocol())]
    assert new_pid != pid
    got = {(r.task_id, r.trial): r.protocol_id for r in dst.records()}
    assert got == {
        (0, 0): new_pid,
        (1, 0): new_pid,
        (0, 1): dst.unknown_protocol_id(),
        (1, 1): dst.unknown_protocol_id(),
    }
    assert dst.protocol_fields()[new_pid] == with_later_fields(protocol())


def test_pooling_conflict_names_the_first_conflicting_pair():
    from smolmamba_cli.results.protocols import pooling_conflict

    fields = {1: None, 2: protocol(), 3: protocol(max_steps={"libero_10": 520}), 4: protocol(noise_seed=7)}
    assert pooling_conflict({2}, fields) is None and pooling_conflict({1}, fields) is None
    assert pooling_conflict({2, 3}, fields) is None  # two suites, one protocol
    assert pooling_conflict({2, 3, 4}, fields) == "protocols 2 and 4 differ in noise_seed (0 vs 7)"
    assert pooling_conflict({1, 2}, fields) == "protocols 1 and 2 differ in protocol (unknown vs recorded)"
    # Versions that list other packages: one more installed does not pool, one more recorded absent does.
    fields[5] = protocol(versions={"mujoco": "3.3.2", "torch": "2.7.1", "transformers": "5.5.4"})
    fields[6] = protocol(versions={"mujoco": "3.3.2", "torch": "2.7.1", "mamba-ssm": None, "triton": None})
    fields[7] = protocol(versions={"mujoco": "3.3.2"})
    assert pooling_conflict({2, 5}, fields) == "protocols 2 and 5 differ in versions.transformers (None vs 5.5.4)"
    assert pooling_conflict({2, 6}, fields) is None
    assert pooling_conflict({3, 6, 7}, fields) == "protocols 3 and 7 differ in versions.torch (2.7.1 vs None)"


def test_a_sweep_refuses_a_run_with_rollouts_under_another_protocol(tmp_path):
    from smolmamba_cli.errors import UserError
    from smolmamba_cli.evaluation.sweep import check_protocols
    from smolmamba_cli.experts import Checkpoint

    store = Store(tmp_path / "s.db")
    ckpt = Checkpoint(tmp_path, "M1", 0, "mamba", 50, (256, 256))
    check_protocols(store, [ckpt], [protocol()])  # no run yet
    run = store.ensure_run("M1", 0)
    store.add_rollout(
        run.id,
        suite="libero_goal",
        task_id=0,
        horizon=1,
        trial=0,
        success=True,
        protocol_id=store.ensure_protocol(protocol()),
    )
    check_protocols(store, [ckpt], [protocol()])
    check_protocols(store, [ckpt], [protocol(max_steps={"libero_10": 520})])  # another suite
    with pytest.raises(
        UserError,
        match=r"M1 seed 0 has rollouts under protocol 2 and this sweep's differs in "
        r"versions.mujoco \(3.3.2 vs 3.17.0\): pass allow_protocol_change=True to add rollouts under it anyway$",
    ):  # the library names run_sweep's parameter; `smva eval` names the flag (test_doctor)
        check_protocols(store, [ckpt], [protocol(versions={"mujoco": "3.17.0", "torch": "2.7.1"})])


def stats_db(path, by_task) -> str:
    """A database of B0 rollouts on libero_goal tasks, each task's under the protocol by_task gives."""
    store = Store(path)
    ids = {t: store.ensure_protocol(p) if p else None for t, p in by_task.items()}
    store.add_records(
        [
            dataclasses.replace(r, protocol_id=ids[r.task_id])
            for r in make_records(tasks=tuple(by_task), seeds=(0, 1), success=lambda *k: k[5] % 2)
        ]
    )
    store.close()
    return str(path)


def smva(*args):
    import subprocess
    import sys

    return subprocess.run([sys.executable, "-m", "smolmamba_cli", *args], capture_output=True, text=True)


def test_stats_refuse_to_pool_protocols_and_select_one(tmp_path):
    db = stats_db(tmp_path / "a.db", {0: protocol(), 1: protocol(noise_seed=5)})
    for cmd in (
        ["stats"],
        ["export", "stats"],
        ["plot", "--out", str(tmp_path / "figs")],
        ["report", "--out", str(tmp_path / "report")],
    ):
        r = smva(*cmd, "--db", db)
        assert r.returncode == 2 and len(r.stderr.strip().splitlines()) == 1, (cmd, r.stderr)
        assert (
            "protocols 2 and 3 differ in noise_seed (0 vs 5)" in r.stderr
            and "select one with --protocol ID" in r.stderr
        )
    assert not (tmp_path / "figs").exists() and not (tmp_path / "report").exists()
    with pytest.raises(StoreError, match=r"select one with protocol=ID \(see smva protocols\)$"):
        Store(db, read_only=True).poolable_records()  # a library caller reads the parameter's name
    r = smva("stats", "--json", "--protocol", "3", "--db", db)
    assert r.returncode == 0, r.stderr
    assert json.loads(r.stdout)["suites"]["libero_goal"]["B0"]["1"]["mean"] == 50.0
    r = smva("report", "--protocol", "3", "--out", str(tmp_path / "report"), "--db", db)
    assert r.returncode == 0, r.stderr
    assert f"smva stats --db {db} --protocol 3" in (tmp_path / "report" / "report.md").read_text()
    r = smva("stats", "--protocol", "9", "--db", db)
    assert r.returncode == 2 and "no protocol 9 (known: 1, 2, 3)" in r.stderr


def test_unknown_rollouts_pool_alone_but_not_with_known_ones(tmp_path):
    r = smva("stats", "--db", stats_db(tmp_path / "a.db", {0: None, 1: None}))
    assert r.returncode == 0, r.stderr
    r = smva("stats", "--db", stats_db(tmp_path / "b.db", {0: None, 1: protocol()}))
    assert r.returncode == 2 and "protocol (unknown vs recorded)" in r.stderr


def test_stats_print_the_same_interval_twice(tmp_path):
    store = Store(tmp_path / "ci.db")
    # Ten tasks whose M1 - B0 differences all differ, so the bootstrap interval depends on its seed.
    rate = {"B0": lambda t: t % 4, "M1": lambda t: (7 * t) % 5}
    store.add_records(
        make_records(
            models=("B0", "M1"),
            tasks=tuple(range(10)),
            trials=tuple(range(5)),
            success=lambda m, s, su, t, h, k: k < rate[m](t),
        )
    )
    store.close()
    db = str(tmp_path / "ci.db")
    runs = [smva("stats", "--paired", "--format", "csv", "--db", db, *extra) for extra in ([], [], ["--seed", "7"])]
    assert all(r.returncode == 0 for r in runs), runs[0].stderr
    assert runs[0].stdout == runs[1].stdout != runs[2].stdout


def test_protocols_command_lists_them(tmp_path):
    db = stats_db(tmp_path / "p.db", {0: protocol(), 1: None})
    r = smva("protocols", "--json", "--db", db)
    assert r.returncode == 0, r.stderr
    rows = json.loads(r.stdout)
    assert [(row["id"], row["rollouts"]) for row in rows] == [(1, 4), (2, 4)]
    assert rows[0]["fingerprint"] == "unknown" and rows[0]["fields"] is None
    assert rows[1]["fields"] == with_later_fields(protocol()) and rows[1]["fingerprint"] == fingerprint(protocol())
    r = smva("protocols", "--db", db)
    assert r.returncode == 0 and fingerprint(protocol())[:12] in r.stdout and "3.3.2" in r.stdout


def test_the_device_is_recorded_as_the_protocol_names_it():
    import torch

    from smolmamba_cli.evaluation.protocol import device_label, eval_device

    capability = torch.backends.cpu.get_cpu_capability().lower()  # test_protocol_fields.py, test_cpu_fused.py
    assert device_label("cpu") == f"cpu ({capability}), scan cpp" and eval_device("cpu") == "cpu"
    assert eval_device(None) == ("cuda" if torch.cuda.is_available() else "cpu")
    if torch.cuda.is_available():
        assert device_label("cuda").startswith(f"cuda ({torch.cuda.get_device_name(0)}), scan ")


@pytest.mark.parametrize("path", ["mamba_ssm", "triton", "torch"])
def test_a_gpu_is_recorded_by_its_model_and_scan(monkeypatch, path):
    """The CUDA branch on any machine: the GPU's model and the scan that runs there name the device (on a
    GPU box the test above checks the real card)."""
    import torch

    from smolmamba_cli.evaluation import protocol
    from smolmamba_cli.policies.smolmamba import selective_scan

    monkeypatch.setattr(torch.cuda, "get_device_name", lambda device=None: "NVIDIA H200")
    monkeypatch.setattr(selective_scan, "scan_path", lambda device: path)
    assert protocol.device_label("cuda") == f"cuda (NVIDIA H200), scan {path}"
    assert protocol.device_label("cuda:0") == f"cuda (NVIDIA H200), scan {path}"
