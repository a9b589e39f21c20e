"""The protocol record: fingerprints, get-or-create, and exports that carry protocols into another database."""

import dataclasses
import json

import pytest

from conftest import make_records
from smolmamba_cli.results.csvio import export_records, import_csv
from smolmamba_cli.results.protocols import PROTOCOL_FIELDS, canonical_json, describe_differences, fingerprint
from smolmamba_cli.results.store import Store


def protocol(**changes) -> dict:
    base = {"versions": {"mujoco": "3.3.2", "torch": "2.7.1"}, "max_steps": {"libero_goal": 300},
            "settle_steps": 10, "camera_size": "256x256", "policy_dtype": "float32", "precision": "fp32",
            "noise_scheme": "crn-v1", "noise_seed": 0, "sim_check": "not-checked"}
    return base | changes


def test_fingerprint_is_canonical_and_fields_are_checked():
    a = protocol()
    b = dict(reversed(list(a.items()))) | {"versions": {"torch": "2.7.1", "mujoco": "3.3.2"}}
    assert fingerprint(a) == fingerprint(b) != fingerprint(protocol(noise_seed=1))
    assert len(fingerprint(a)) == 64 and set(json.loads(canonical_json(a))) == set(PROTOCOL_FIELDS)
    with pytest.raises(ValueError, match="missing"):
        fingerprint({"versions": {}})


def test_differences_name_nested_keys():
    other = protocol(versions={"mujoco": "3.17.0", "torch": "2.7.1"}, noise_seed=3)
    assert describe_differences(protocol(), other) == "versions.mujoco (3.3.2 vs 3.17.0), noise_seed (0 vs 3)"
    assert describe_differences(protocol(), None) == "unknown protocol"
    assert describe_differences(protocol(), protocol()) == ""


def test_ensure_protocol_is_get_or_create(tmp_path):
    store = Store(tmp_path / "p.db")
    pid = store.ensure_protocol(protocol())
    assert store.ensure_protocol(protocol()) == pid
    assert store.ensure_protocol(protocol(max_steps={"libero_goal": 20})) not in (pid, store.unknown_protocol_id())
    assert store.protocol_fields()[pid] == protocol()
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
    assert got == {(0, 0): new_pid, (1, 0): new_pid, (0, 1): dst.unknown_protocol_id(),
                   (1, 1): dst.unknown_protocol_id()}
    assert dst.protocol_fields()[new_pid] == protocol()
