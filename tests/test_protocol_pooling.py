"""results.protocols in process, exactly: the canonical JSON and its refusals, the one spelling of values that
have two, and what differences and pooling_conflict name (test_protocols checks the same through the store
and the CLI). Written against mutation testing (`make mutate`)."""

import hashlib
import json

import pytest

from smolmamba_cli.results.protocols import (
    LATER_FIELDS,
    LEGACY_SIM_CHECK_PASS,
    PROTOCOL_FIELDS,
    SIM_CHECK_PASS,
    canonical_json,
    describe_differences,
    differences,
    fingerprint,
    pooling_conflict,
    with_later_fields,
)


def protocol(**changes) -> dict:
    base = {
        "versions": {"mujoco": "3.3.2", "torch": "2.7.1"},
        "max_steps": {"libero_goal": 300, "libero_10": 520},
        "settle_steps": 10,
        "camera_size": "256x256",
        "policy_dtype": "float32",
        "precision": "fp32",
        "noise_scheme": "crn-v2",
        "noise_seed": 0,
        "sim_check": "not-checked",
    }
    return base | changes


def test_canonical_json_is_sorted_compact_and_leaves_unset_later_fields_out():
    text = canonical_json(protocol())
    assert text == json.dumps(protocol(), sort_keys=True, separators=(",", ":"))
    assert " " not in text.replace("256x256", "") and list(json.loads(text)) == sorted(protocol())
    with_device = json.loads(canonical_json(protocol(device="cpu", rtc=None)))
    assert with_device["device"] == "cpu" and "rtc" not in with_device and "batching" not in with_device
    assert with_later_fields({"a": 1}) == dict.fromkeys(LATER_FIELDS) | {"a": 1}
    assert with_later_fields({"device": "cpu"})["device"] == "cpu"


def test_canonical_json_names_missing_and_unexpected_fields():
    fields = protocol(colour="red")
    del fields["noise_seed"]
    with pytest.raises(ValueError) as e:
        canonical_json(fields)
    assert str(e.value) == "protocol fields: missing ['noise_seed'], unexpected ['colour']"
    with pytest.raises(ValueError, match=r"missing \[\], unexpected \['colour'\]"):
        canonical_json(protocol(colour="red"))


def test_the_fingerprint_hashes_one_spelling():
    assert fingerprint(protocol()) == hashlib.sha256(canonical_json(protocol()).encode()).hexdigest()
    # Without a device the later packages count only when installed; with one, absent and null are one.
    bare = protocol()
    assert fingerprint(bare) == fingerprint(protocol(versions=bare["versions"] | {"triton": None}))
    assert fingerprint(bare) != fingerprint(protocol(versions=bare["versions"] | {"triton": "3.3"}))
    dev = protocol(device="cpu")
    nulls = protocol(device="cpu", versions=dev["versions"] | {"triton": None, "mamba-ssm": None})
    assert fingerprint(dev) == fingerprint(nulls)
    assert fingerprint(dev) == hashlib.sha256(canonical_json(nulls).encode()).hexdigest()
    assert fingerprint(protocol(sim_check=SIM_CHECK_PASS)) == fingerprint(protocol(sim_check=LEGACY_SIM_CHECK_PASS))
    assert fingerprint(protocol(sim_check=SIM_CHECK_PASS)) != fingerprint(bare)
    assert (
        fingerprint(protocol(versions="odd"))
        == hashlib.sha256(canonical_json(protocol(versions="odd")).encode()).hexdigest()
    )


def test_differences_name_each_conflict_as_recorded():
    a = protocol()
    b = protocol(
        versions={"mujoco": "3.17.0", "robosuite": "1.5"},
        max_steps={"libero_goal": 400, "libero_spatial": 220},
        noise_seed=1,
        sim_check=SIM_CHECK_PASS,
    )
    assert differences(a, b) == [
        ("versions.mujoco", "3.3.2", "3.17.0"),
        ("versions.robosuite", None, "1.5"),
        ("versions.torch", "2.7.1", None),
        ("max_steps.libero_goal", 300, 400),  # only the suites both evaluated
        ("noise_seed", 0, 1),
        ("sim_check", "not-checked", SIM_CHECK_PASS),  # as recorded, not as hashed
    ]
    assert describe_differences(a, b) == (
        "versions.mujoco (3.3.2 vs 3.17.0), versions.robosuite (None vs 1.5), versions.torch (2.7.1 vs None), "
        f"max_steps.libero_goal (300 vs 400), noise_seed (0 vs 1), sim_check (not-checked vs {SIM_CHECK_PASS})"
    )
    assert differences(a, protocol(max_steps={"libero_spatial": 220})) == []  # no suite in common
    assert differences(a, protocol(sim_check=LEGACY_SIM_CHECK_PASS)) == [
        ("sim_check", "not-checked", LEGACY_SIM_CHECK_PASS)
    ]
    assert differences(protocol(sim_check=SIM_CHECK_PASS), protocol(sim_check=LEGACY_SIM_CHECK_PASS)) == []
    assert differences(a, protocol(versions="3.3.2")) == [("versions", a["versions"], "3.3.2")]
    assert differences(a, a | {"device": "cpu"}) == [("device", None, "cpu")]
    assert [f for f, _, _ in differences(a, protocol(settle_steps=20, camera_size="128x128"))] == [
        "settle_steps",
        "camera_size",
    ]  # in PROTOCOL_FIELDS order
    assert PROTOCOL_FIELDS.index("settle_steps") < PROTOCOL_FIELDS.index("camera_size")


def test_the_unknown_protocol_differs_from_every_recorded_one():
    assert differences(None, None) == []
    assert differences(None, protocol()) == [("protocol", "unknown", "recorded")]
    assert differences(protocol(), None) == [("protocol", "recorded", "unknown")]
    assert describe_differences(protocol(), None) == "protocol (recorded vs unknown)"


def test_pooling_conflict_names_the_first_conflicting_pair_in_id_order():
    fields = {1: protocol(), 2: protocol(), 3: protocol(noise_seed=5), 4: None, 5: protocol(noise_seed=6)}
    assert pooling_conflict([2, 1, 2, 1], fields) is None
    assert pooling_conflict([1], fields) is None and pooling_conflict([], fields) is None
    assert pooling_conflict([3, 2, 1], fields) == "protocols 1 and 3 differ in noise_seed (0 vs 5)"
    assert pooling_conflict([5, 3], fields) == "protocols 3 and 5 differ in noise_seed (5 vs 6)"
    assert pooling_conflict([4, 2], fields) == "protocols 2 and 4 differ in protocol (recorded vs unknown)"
    assert pooling_conflict([4], fields) is None
    assert pooling_conflict([1, 3, 5], fields) == "protocols 1 and 3 differ in noise_seed (0 vs 5)"  # not 1 and 5


def test_rtc_settings_set_on_one_side_only_do_not_keep_rollouts_apart():
    """A sweep without rtc cells records no RTC settings; its rollouts pool with (and add to the run of) one
    that had them. Two different settings still conflict, and every other field as before."""
    rtc = {"guidance": 10.0, "schedule": "linear", "rtc_overlap": 10}
    with_rtc, without = protocol(rtc=rtc), protocol()
    assert describe_differences(without, with_rtc) == f"rtc (None vs {rtc})"  # shown where protocols are listed
    assert describe_differences(without, with_rtc, conflicts_only=True) == ""
    assert describe_differences(with_rtc, without, conflicts_only=True) == ""  # either side unset
    assert pooling_conflict([1, 2], {1: without, 2: with_rtc}) is None
    other = protocol(rtc=rtc | {"guidance": 5.0})
    assert describe_differences(with_rtc, other, conflicts_only=True) == "rtc.guidance (10.0 vs 5.0)"
    assert pooling_conflict([1, 2], {1: with_rtc, 2: other}) == "protocols 1 and 2 differ in rtc.guidance (10.0 vs 5.0)"
    seeded = protocol(noise_seed=1)
    assert describe_differences(seeded, with_rtc, conflicts_only=True) == "noise_seed (1 vs 0)"
