"""`smva protocols`: the evaluation protocols rollouts were made under (see results.protocols)."""

from __future__ import annotations

from .common import DbOption, JsonOption, console, open_store


def protocol_rows(store) -> list[dict]:
    """One dict per protocol: id, fingerprint, rollouts, and its fields (None for the unknown protocol)."""
    counts, fields = store.protocol_counts(), store.protocol_fields()
    return [
        {
            "id": p.id,
            "fingerprint": p.fingerprint,
            "rollouts": counts.get(p.id, 0),
            "created_at": p.created_at.isoformat(),
            "fields": fields[p.id],
        }
        for p in store.protocols()
    ]


def describe(row: dict) -> list[str]:
    """A protocol as a few lines of text: its id and use, then its fields."""
    f = row["fields"]
    head = f"protocol {row['id']} ({row['fingerprint'][:12]}): {row['rollouts']} rollouts"
    if f is None:
        return [head, "  unknown: stored before protocols were recorded, or imported without one"]
    versions = ", ".join(f"{k} {v}" for k, v in (f["versions"] or {}).items())
    steps = ", ".join(f"{s} {n}" for s, n in (f["max_steps"] or {}).items())
    return [
        head,
        f"  versions: {versions or '-'}",
        f"  max steps: {steps or '-'}; settle steps: {f['settle_steps']}; camera: {f['camera_size']}",
        f"  policy: {f['policy_dtype']}, {f['precision']}, on {f['device'] or 'a device not recorded'}; noise: "
        f"{f['noise_scheme']} seed {f['noise_seed']}; sim check: {f['sim_check']}",
    ]


def protocols_cmd(db: DbOption = None, json_out: JsonOption = False):
    """List the evaluation protocols (versions, step limits, camera, dtype, device, noise, simulator check) with
    the number of rollouts under each. `smva stats --protocol ID` selects one."""
    import json

    with open_store(db, read_only=True) as store:
        rows = protocol_rows(store)
    if json_out:
        console.print_json(json.dumps(rows))
        return
    for row in rows:
        for line in describe(row):
            console.print(line, markup=False, highlight=False)
