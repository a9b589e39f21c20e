"""The evaluation protocol as a record: its fields, canonical fingerprint, and how two protocols differ.

A protocol is everything besides the policy that can change a rollout's outcome: simulator and package
versions, step limits, settle steps, camera size, the policy's precision, the sampler noise, and the
simulator check. Rollouts of different protocols are not comparable, so they never pool silently.
"""

from __future__ import annotations

import hashlib
import json

# The fields that define a protocol, in display order (columns of the `protocols` table).
PROTOCOL_FIELDS = ("versions", "max_steps", "settle_steps", "camera_size", "policy_dtype", "precision",
                   "noise_scheme", "noise_seed", "sim_check")
# Rollouts stored before protocols were recorded (or imported without one): every field unknown.
UNKNOWN_FINGERPRINT = "unknown"


def canonical_json(fields: dict) -> str:
    """The protocol fields as one JSON text: sorted keys, no spaces, so equal protocols give equal text."""
    missing = [f for f in PROTOCOL_FIELDS if f not in fields]
    extra = [f for f in fields if f not in PROTOCOL_FIELDS]
    if missing or extra:
        raise ValueError(f"protocol fields: missing {missing}, unexpected {extra}")
    return json.dumps({f: fields[f] for f in PROTOCOL_FIELDS}, sort_keys=True, separators=(",", ":"))


def fingerprint(fields: dict) -> str:
    """sha256 of the canonical JSON (hex): the identity of a protocol across databases."""
    return hashlib.sha256(canonical_json(fields).encode()).hexdigest()


def differences(a: dict | None, b: dict | None) -> list[str]:
    """The fields where two protocols differ; a nested dict (versions, max_steps) names its keys,
    e.g. 'versions.mujoco'. None stands for the unknown protocol (every field differs)."""
    if a is None or b is None:
        return [] if a is b else ["unknown protocol"]
    out = []
    for f in PROTOCOL_FIELDS:
        x, y = a.get(f), b.get(f)
        if isinstance(x, dict) and isinstance(y, dict):
            out += [f"{f}.{k}" for k in sorted(set(x) | set(y)) if x.get(k) != y.get(k)]
        elif x != y:
            out.append(f)
    return out


def describe_differences(a: dict | None, b: dict | None) -> str:
    """'versions.mujoco (3.3.2 vs 3.17.0), noise_seed (0 vs 1)': what a one-line error names."""
    parts = []
    for name in differences(a, b):
        if "." in name:
            field, key = name.split(".", 1)
            x, y = (a or {}).get(field, {}).get(key), (b or {}).get(field, {}).get(key)
        elif name in PROTOCOL_FIELDS:
            x, y = a.get(name), b.get(name)
        else:
            parts.append(name)
            continue
        parts.append(f"{name} ({x} vs {y})")
    return ", ".join(parts)


__all__ = ["PROTOCOL_FIELDS", "UNKNOWN_FINGERPRINT", "canonical_json", "describe_differences", "differences",
           "fingerprint"]
