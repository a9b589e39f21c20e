"""Whether the Hugging Face hub answers, asked once per process with a short timeout.

Left to itself, huggingface_hub retries each request to a hub that does not answer five times (about
30 s, a warning per try) before a file that is not cached fails. Asked first, a hub id that is not in
the cache fails at once with one line, and one that is loads from the cache."""

from __future__ import annotations

import functools

TIMEOUT_S = 3.0


@functools.cache
def hub_problem() -> str | None:
    """None when the hub answered; else why it cannot be used (HF_HUB_OFFLINE is set, or the endpoint does
    not answer), and from then on huggingface_hub (and transformers and lerobot through it) runs offline."""
    from huggingface_hub import constants

    if constants.HF_HUB_OFFLINE:
        return "HF_HUB_OFFLINE is set"
    import httpx

    try:
        httpx.head(constants.ENDPOINT, timeout=TIMEOUT_S)  # any HTTP status is an answer
    except httpx.HTTPError as exc:
        constants.HF_HUB_OFFLINE = True  # what huggingface_hub's offline mode reads at every request
        reason = str(exc) or type(exc).__name__
        return f"the hub {constants.ENDPOINT} does not answer ({reason})"
    return None
