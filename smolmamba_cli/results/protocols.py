"""The evaluation protocol as a record: its fields, canonical fingerprint, and how two protocols differ.

A protocol is everything besides the policy that can change a rollout's outcome: simulator and package
versions, step limits, settle steps, camera size, the policy's precision and the device it ran on, the
sampler noise, and the simulator check. Rollouts of different protocols are not comparable, so they never pool silently.
"""

from __future__ import annotations

import hashlib
import json

# The fields that define a protocol, in display order (columns of the `protocols` table).
PROTOCOL_FIELDS = (
    "versions",
    "max_steps",
    "settle_steps",
    "camera_size",
    "policy_dtype",
    "precision",
    "device",
    "noise_scheme",
    "noise_seed",
    "sim_check",
    "batching",
    "rtc",
    "robot",
)
# Fields added after protocols were first recorded (device: migration 0006; batching, rtc: 0008; robot: 0011):
# they enter the canonical JSON only when set, so the fingerprints of protocols stored before them stay what they
# were. A caller may leave them out: absent is unset.
LATER_FIELDS = ("device", "batching", "rtc", "robot")
# Fields that only the rollouts of one execution mode depend on (rtc: RTC's settings, recorded when a sweep runs
# rtc cells). Unset on one side is no conflict: a sweep without rtc cells pools with one that had them, and adds
# to its run; two different settings of the field conflict as any field does.
MODE_FIELDS = ("rtc",)
# Dict fields of which each protocol holds only some keys (the suites it evaluated).
PARTIAL_FIELDS = ("max_steps",)
# Package versions recorded since migration 0006, with `device`; absent and null both say "not installed".
# The fingerprint spells them as a protocol of its kind was stored (absent without a device, null with
# one), so that stored protocols keep their fingerprints and the two spellings never make two protocols.
LATER_VERSIONS = ("triton", "mamba-ssm")
# The simulator gate's verdict: it says what the check covers (only bodies on free joints of the four base
# suites' quick scenes; no LIBERO-PRO scene). It used to say "pass" for the same check, so the fingerprint
# hashes it as "pass", and protocols stored before keep their fingerprints and pool with new ones.
SIM_CHECK_PASS = "pass (base suites, free bodies)"
LEGACY_SIM_CHECK_PASS = "pass"
# Rollouts stored before protocols were recorded (or imported without one): every field unknown.
UNKNOWN_FINGERPRINT = "unknown"


def canonical_json(fields: dict) -> str:
    """The protocol fields as one JSON text: sorted keys, no spaces, so equal protocols give equal text."""
    fields = with_later_fields(fields)
    missing = [f for f in PROTOCOL_FIELDS if f not in fields]
    extra = [f for f in fields if f not in PROTOCOL_FIELDS]
    if missing or extra:
        raise ValueError(f"protocol fields: missing {missing}, unexpected {extra}")
    kept = {f: fields[f] for f in PROTOCOL_FIELDS if f not in LATER_FIELDS or fields[f] is not None}
    return json.dumps(kept, sort_keys=True, separators=(",", ":"))


def with_later_fields(fields: dict) -> dict:
    """The fields with each LATER_FIELDS name they leave out set to None (unset)."""
    return dict.fromkeys(LATER_FIELDS) | fields


def fingerprint(fields: dict) -> str:
    """sha256 of the canonical JSON (hex), each value in one spelling: the identity of a protocol across
    databases."""
    return hashlib.sha256(canonical_json(_one_spelling(fields)).encode()).hexdigest()


def _one_spelling(fields: dict) -> dict:
    """The fields with one spelling for each value that has two (LATER_VERSIONS, SIM_CHECK_PASS)."""
    out = dict(fields)
    versions = out.get("versions")
    if isinstance(versions, dict):
        if out.get("device") is None:
            out["versions"] = {k: v for k, v in versions.items() if k not in LATER_VERSIONS or v is not None}
        else:
            out["versions"] = dict.fromkeys(LATER_VERSIONS) | versions
    if out.get("sim_check") == SIM_CHECK_PASS:
        out["sim_check"] = LEGACY_SIM_CHECK_PASS
    return out


def differences(a: dict | None, b: dict | None) -> list[tuple[str, object, object]]:
    """(field, value in a, value in b) where two protocols conflict; None stands for the unknown protocol.

    Nested fields name their keys ('versions.mujoco'). `max_steps` holds the limits of the suites a sweep
    evaluated, so only suites in both count: sweeping two suites one after the other is one protocol."""
    if a is None or b is None:
        return (
            []
            if a is b
            else [("protocol", "unknown" if a is None else "recorded", "unknown" if b is None else "recorded")]
        )
    out = []
    same_a, same_b = _one_spelling(a), _one_spelling(b)
    for f in PROTOCOL_FIELDS:
        x, y = same_a.get(f), same_b.get(f)
        if isinstance(x, dict) and isinstance(y, dict):
            keys = set(x) & set(y) if f in PARTIAL_FIELDS else set(x) | set(y)
            out += [(f"{f}.{k}", x.get(k), y.get(k)) for k in sorted(keys) if x.get(k) != y.get(k)]
        elif x != y:
            out.append((f, a.get(f), b.get(f)))  # as recorded
    return out


def describe_differences(a: dict | None, b: dict | None, *, conflicts_only: bool = False) -> str:
    """'versions.mujoco (3.3.2 vs 3.17.0), noise_seed (0 vs 1)': what a one-line error names. conflicts_only:
    only what keeps rollouts of a and b apart, every difference but a MODE_FIELDS field set on one side only
    ('' when they may pool)."""
    diffs = differences(a, b)
    if conflicts_only:
        diffs = [(n, x, y) for n, x, y in diffs if not (n in MODE_FIELDS and (x is None or y is None))]
    return ", ".join(f"{name} ({x} vs {y})" for name, x, y in diffs)


def pooling_conflict(protocol_ids, fields: dict[int, dict | None]) -> str | None:
    """Why rollouts under these protocols must not be pooled (the first conflicting pair), or None.

    Rollouts of the unknown protocol pool only with each other: nothing says they match a known one."""
    ids = sorted(set(protocol_ids))
    for i, a in enumerate(ids):
        for b in ids[i + 1 :]:
            diff = describe_differences(fields[a], fields[b], conflicts_only=True)
            if diff:
                return f"protocols {a} and {b} differ in {diff}"
    return None


__all__ = [
    "LATER_FIELDS",
    "MODE_FIELDS",
    "LATER_VERSIONS",
    "LEGACY_SIM_CHECK_PASS",
    "PARTIAL_FIELDS",
    "PROTOCOL_FIELDS",
    "SIM_CHECK_PASS",
    "UNKNOWN_FINGERPRINT",
    "canonical_json",
    "describe_differences",
    "differences",
    "fingerprint",
    "pooling_conflict",
    "with_later_fields",
]
