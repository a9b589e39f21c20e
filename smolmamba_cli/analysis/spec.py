"""How every interval and test of an analysis is computed: one frozen spec, passed whole.

`smva stats`, `smva export stats`, `smva plot`, `smva report` and `smva power` build it once from their
flags (whose defaults are this spec's); the summary, the paired contrasts, robustness, the sequential
replay, power planning and the report take it, and a summary keeps the one it was computed with.
Stdlib only: the reading commands import it at start.
"""

from __future__ import annotations

from dataclasses import dataclass

from ..errors import ParamError

BOOTSTRAPS = ("tasks", "tasks+seeds")
INTERVALS = ("wilson", "exact")


@dataclass(frozen=True)
class InferenceSpec:
    """resamples: bootstrap resamples of the tasks. level: confidence of every interval (and 1 - a test's
    level in power planning). seed: of the bootstrap, the random sign flips and STEP's randomisation;
    fixed, so that the same command prints the same intervals and p-values every time (None: fresh).
    bootstrap: what the bootstrap resamples, "tasks" or "tasks+seeds" (each model's training seeds too).
    interval: of every rate, "wilson" (score) or "exact" (Clopper-Pearson)."""

    resamples: int = 10_000
    level: float = 0.95
    seed: int | None = 0
    bootstrap: str = "tasks"
    interval: str = "wilson"

    def check(self) -> InferenceSpec:
        """The spec itself, once every field is valid (ParamError names the first that is not)."""
        if self.resamples < 1:
            raise ParamError("resamples", f"must be >= 1, got {self.resamples}")
        if not 0 < self.level < 1:
            raise ParamError("level", f"must be between 0 and 1 (exclusive), got {self.level}")
        if self.bootstrap not in BOOTSTRAPS:
            raise ParamError("bootstrap", f"must be one of {', '.join(BOOTSTRAPS)} (got {self.bootstrap!r})")
        if self.interval not in INTERVALS:
            raise ParamError("interval", f"must be one of {', '.join(INTERVALS)} (got {self.interval!r})")
        return self


# Power planning generalises over retraining by default: a planned experiment trains new seeds.
PLANNING = InferenceSpec(bootstrap="tasks+seeds")
