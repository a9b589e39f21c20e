"""Anytime-valid tests of candidate vs baseline on matched trial pairs, looked at after every round.

Round k holds trial k of every task and seed of both models (trials matched as McNemar matches them,
inference.matched_trials). Looking after each round and stopping once a difference shows keeps the
error at alpha, which fixed-sample p-values do not.

"paired" (the default): on the discordant pairs, b where only the baseline succeeded and c where only
the candidate did, H0 says the candidate wins a discordant pair with probability 1/2. The e-value is
the likelihood ratio of a Beta(PRIOR, PRIOR) mixture over that probability against 1/2,

    E = B(PRIOR + c, PRIOR + b) / B(PRIOR, PRIOR) * 2^(b + c),

a nonnegative martingale under H0, so by Ville's inequality P(E ever reaches 1/alpha) <= alpha. The
anytime p is 1 / its running maximum (capped at 1). The prior is symmetric, so the test is two-sided:
a rejection decides for whoever had more discordant wins when that maximum was set.

What a decision is about (the claim): the paired test pools every seed pair's discordant pairs (the i-th
seed of each model), so it tests "these trained networks win discordant pairs equally often", not "these
architectures are equal": each network has its own offset from its training seed, so two networks of one
architecture differ too, and with enough trials the test finds that. claim "architecture" makes the seed
pair the unit: a pair counts for whichever model won more of its discordant pairs over all its trials (a tie
counts for neither), and the same mixture e-process, with prior Beta(SEED_PRIOR, SEED_PRIOR), runs over
the seed pairs in seed order. If the architectures are equal, the two networks of a pair are exchangeable,
so each pair's win is a fair coin however much seeds vary, and alpha holds; it needs many seeds (at one cell
and alpha 0.05, seven pairs all won at least; nine at 0.05 / 3), and each pair's trials fixed in advance.

"step": STEP (Snyder et al., RSS 2025), through the sequentialized-barnard-tests package: an unpaired
test of the two success rates (it ignores which trials were matched). It gives a decision, no p.

Several cells (horizons, or suites x horizons) are one family. The paired test applies Holm to the
anytime p-values after every round; STEP, which has no p, splits alpha over the cells (Bonferroni).
Both keep the family-wise error at alpha however often one looks. A decided cell is frozen, as a
sweep stops it: its later trials, if any were run, are not used. So `sequential` over the rollouts a
sequential sweep has stored so far gives the cells the sweep must stop, and over a finished fixed
sweep, the round a sequential one would have stopped at.
"""

from __future__ import annotations

import math
from collections import defaultdict
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from ..errors import ParamError, UserError
from .inference import holm_array, matched_trials

TESTS = ("paired", "step")
CLAIMS = ("networks", "architecture")
CLAIM_TEXT = {
    "networks": "these trained networks (each seed pair's) win matched trials equally often",
    "architecture": "the architectures are equal (a seed pair is the unit, so seed variance is allowed for)",
}
PRIOR = 10.0  # Beta(10, 10): sd 0.11 around 1/2, the moderate effects a sequential test is for (README)
# Beta(1/2, 1/2) over a seed pair's chance of winning: seeds are few and an architecture's edge, if any, shows in
# most of them. E after c pairs all won: 14 at c = 6, 27 at 7, 95 at 9 (a fixed sign test needs 6 at 0.05).
SEED_PRIOR = 0.5
UNDECIDED = "undecided"
STEP_PACKAGE = "sequentialized-barnard-tests"


def check(alpha: float, test: str, claim: str = "networks") -> None:
    if not 0 < alpha < 1:
        raise ParamError("alpha", f"must be between 0 and 1 (exclusive), got {alpha}")
    if test not in TESTS:
        raise ParamError("test", f"must be one of {', '.join(TESTS)} (got {test!r})")
    if claim not in CLAIMS:
        raise ParamError("claim", f"must be one of {', '.join(CLAIMS)} (got {claim!r})")
    if claim != "networks" and test != "paired":
        raise ParamError("claim", f"{claim} needs test paired (STEP pools the networks' trials)")


def log_e_value(b: np.ndarray, c: np.ndarray, prior: float = PRIOR) -> np.ndarray:
    """log of the mixture likelihood ratio after b baseline and c candidate discordant wins (elementwise)."""
    from scipy.special import betaln  # only here: `smva stats` checks for sequential designs at start

    b, c = np.asarray(b, dtype=float), np.asarray(c, dtype=float)
    return betaln(prior + c, prior + b) - betaln(prior, prior) + (b + c) * math.log(2)


@dataclass(frozen=True)
class Decisions:
    """What the paired test decides, per family (leading axes) and cell (last axis)."""

    round: np.ndarray  # 0-based round of the decision, -1 undecided
    sign: np.ndarray  # +1 candidate, -1 baseline, 0 undecided
    log_e: np.ndarray  # (..., cells, rounds) the e-value's log after each round, frozen once decided
    p: np.ndarray  # (..., cells, rounds) the anytime p after each round, frozen once decided
    p_holm: np.ndarray  # (..., cells) Holm-adjusted anytime p after the last round


def paired_decisions(b: np.ndarray, c: np.ndarray, alpha: float, prior: float = PRIOR) -> Decisions:
    """The paired test on cumulative discordant counts b, c of shape (..., cells, rounds).

    After each round the anytime p of every cell not yet decided is updated, Holm adjusts the family's,
    and a cell whose adjusted p is <= alpha is decided and frozen. Its side is the one the running maximum
    of E was built on, recorded when that maximum was set: Holm can decide a cell rounds later, when its
    current counts may be tied or reversed. A side of 0 (no maximum above E_0 = 1) is never decided. Every
    operation is over arrays, so the simulations run this code on many families at once."""
    log_e = log_e_value(b, c, prior)
    shape, rounds = log_e.shape[:-1], log_e.shape[-1]
    decided = np.full(shape, -1)
    sign = np.zeros(shape, dtype=int)
    best = np.zeros(shape)  # running max of log E; E_0 = 1
    side = np.zeros(shape, dtype=int)  # sign of c - b where `best` was last set
    frozen_e, frozen_p = np.empty(log_e.shape), np.empty(log_e.shape)
    for r in range(rounds):
        live = decided < 0
        higher = live & (log_e[..., r] > best)
        best = np.where(higher, log_e[..., r], best)
        side = np.where(higher, np.sign(c[..., r] - b[..., r]).astype(int), side)
        frozen_e[..., r] = np.where(live, log_e[..., r], frozen_e[..., r - 1] if r else 0.0)
        frozen_p[..., r] = np.minimum(1.0, np.exp(-best))
        now = live & (side != 0) & (holm_array(frozen_p[..., r]) <= alpha)
        decided = np.where(now, r, decided)
        sign = np.where(now, side, sign)
    return Decisions(decided, sign, frozen_e, frozen_p, holm_array(frozen_p[..., -1]))


def seed_units(b: np.ndarray, c: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per-seed cumulative counts (..., seeds, rounds) -> the architecture claim's cumulative counts over seed
    pairs (..., seeds): pairs won by the baseline and by the candidate, each on all its rounds."""
    last = np.sign(c[..., -1] - b[..., -1])
    return (last < 0).cumsum(axis=-1), (last > 0).cumsum(axis=-1)


def claim_decisions(b: np.ndarray, c: np.ndarray, alpha: float, claim: str) -> Decisions:
    """The paired test of `claim` on per-seed cumulative counts (..., cells, seeds, rounds): "networks" pools the
    seed pairs, round by round; "architecture" runs over the seed pairs (its rounds are seed pairs)."""
    if claim == "networks":
        return paired_decisions(b.sum(axis=-2), c.sum(axis=-2), alpha)
    return paired_decisions(*seed_units(b, c), alpha, SEED_PRIOR)


# --- the replay of stored rollouts ----------------------------------------------------------------


@dataclass(frozen=True)
class CellPairs:
    """The matched trial pairs of one cell in the order a sweep runs them: round, then suite, task, seed."""

    base: np.ndarray  # (P,) bool: the baseline succeeded
    cand: np.ndarray  # (P,) bool
    round: np.ndarray  # (P,) 0-based round (index into Replay.trials)
    seed: np.ndarray  # (P,) the seed pair: the i-th seed of each model


def cell_pairs(
    records: Iterable, baseline: str, candidate: str, by_suite: bool = False
) -> tuple[list[int], dict[tuple, CellPairs]]:
    """The rounds (the trial indices, ascending) and each cell's pairs; a cell is (suite or None, horizon)."""
    matched = matched_trials(records, baseline, candidate)
    trials = sorted({key[4] for key in matched})
    index = {t: i for i, t in enumerate(trials)}
    grouped: dict[tuple, list] = defaultdict(list)
    for (seed, suite, task, horizon, trial), (base_ok, cand_ok, _) in matched.items():
        grouped[(suite if by_suite else None, horizon)].append((index[trial], suite, task, seed, base_ok, cand_ok))
    cells = {}
    for key in sorted(grouped, key=lambda k: (k[0] or "", k[1])):
        rows = sorted(grouped[key])
        cells[key] = CellPairs(
            np.array([r[4] for r in rows], dtype=bool),
            np.array([r[5] for r in rows], dtype=bool),
            np.array([r[0] for r in rows], dtype=int),
            np.array([r[3] for r in rows], dtype=int),
        )
    return trials, cells


@dataclass(frozen=True)
class RoundValue:
    round: int  # 1-based
    b: int  # cumulative discordant pairs the baseline won
    c: int
    e_value: float
    p_anytime: float


@dataclass(frozen=True)
class CellResult:
    decision: str  # "candidate", "baseline" or "undecided"
    round: int | None  # 1-based round of the decision (claim architecture: the seed pair)
    rounds: int  # rounds in the data (claim architecture: seed pairs)
    rollouts_used: int  # both models' rollouts up to the decision (all of them when undecided)
    rollouts_total: int
    e_value: float | None  # at the decision (or the last round); None for STEP
    p_anytime: float | None
    p_holm: float | None
    path: list[RoundValue] = field(default_factory=list)  # after each round; empty for STEP


@dataclass(frozen=True)
class Replay:
    test: str
    alpha: float
    baseline: str
    candidate: str
    trials: list[int]  # the trial index of each round
    cells: dict[tuple, CellResult]  # (suite or None, horizon) -> result
    by_suite: bool
    notes: list[str]
    claim: str = "networks"  # what a decision supports: CLAIM_TEXT

    def decided(self) -> dict[tuple, str]:
        """The cells a sequential sweep stops: {cell: "candidate" or "baseline"}."""
        return {k: r.decision for k, r in self.cells.items() if r.decision != UNDECIDED}


def replay(
    records: Iterable,
    baseline: str,
    candidate: str,
    *,
    alpha: float = 0.05,
    test: str = "paired",
    by_suite: bool = False,
    seed: int = 0,
    planned_trials: int | None = None,
    claim: str = "networks",
) -> Replay:
    """The sequential test over stored rollouts, round by round (module docstring). `seed` drives STEP's
    randomised decisions, so a replay repeats exactly. A sweep in rounds calls it after each complete
    round on the rollouts stored so far and stops the cells of `Replay.decided()`; it passes the trials
    it plans (`planned_trials`), from which STEP sizes its policy, so that every round's call and the
    replay of the stopped sweep use the same one (without it, the pairs stored). `claim` "architecture" runs
    over the seed pairs instead of the rounds (module docstring)."""
    check(alpha, test, claim)
    records = list(records)
    present = {r.model for r in records}
    if baseline == candidate or not {baseline, candidate} <= present:
        raise UserError(
            f"a sequential test needs two models, baseline {baseline} and candidate {candidate} "
            f"(selected: {', '.join(sorted(present)) or 'none'})"
        )
    trials, cells = cell_pairs(records, baseline, candidate, by_suite)
    if not cells:
        raise UserError(f"no trial of {baseline} matches one of {candidate} (seed index, suite, task, horizon, trial)")
    rounds = len(trials)
    if test == "paired":
        results, notes = _paired(cells, rounds, alpha, claim), []
    else:
        per_round = {k: np.bincount(p.round, minlength=rounds) for k, p in cells.items()}
        results, notes = _step(cells, per_round, rounds, alpha, seed, planned_trials)
    return Replay(test, alpha, baseline, candidate, trials, results, by_suite, notes, claim)


def _used(pairs_per_round: np.ndarray, decided: int) -> int:
    return 2 * int(pairs_per_round[: decided + 1].sum() if decided >= 0 else pairs_per_round.sum())


def _paired(cells: dict, trial_rounds: int, alpha: float, claim: str) -> dict[tuple, CellResult]:
    keys = list(cells)
    seeds = 1 + max(int(p.seed.max()) for p in cells.values())
    counts = np.zeros((2, len(keys), seeds, trial_rounds), dtype=int)
    for i, k in enumerate(keys):
        p = cells[k]
        np.add.at(counts[0, i], (p.seed, p.round), p.base & ~p.cand)
        np.add.at(counts[1, i], (p.seed, p.round), p.cand & ~p.base)
    counts = counts.cumsum(axis=3)
    d = claim_decisions(*counts, alpha, claim)
    if claim == "networks":
        b, c = counts.sum(axis=2)
        unit = {k: p.round for k, p in cells.items()}
    else:
        b, c = seed_units(*counts)
        unit = {k: p.seed for k, p in cells.items()}
    rounds = b.shape[-1]
    per_round = {k: np.bincount(u, minlength=rounds) for k, u in unit.items()}
    out = {}
    for i, k in enumerate(keys):
        r = int(d.round[i])
        at = r if r >= 0 else rounds - 1
        upto = at + 1
        path = [
            RoundValue(j + 1, int(b[i, j]), int(c[i, j]), float(np.exp(d.log_e[i, j])), float(d.p[i, j]))
            for j in range(upto)
        ]
        out[k] = CellResult(
            {1: "candidate", -1: "baseline"}.get(int(d.sign[i]), UNDECIDED),
            r + 1 if r >= 0 else None,
            rounds,
            _used(per_round[k], r),
            _used(per_round[k], -1),
            float(np.exp(d.log_e[i, at])),
            float(d.p[i, at]),
            float(d.p_holm[i]),
            path,
        )
    return out


# --- STEP -----------------------------------------------------------------------------------------


def _step_module():
    try:
        import sequentialized_barnard_tests as sbt
    except ImportError:
        raise UserError(
            f"test 'step' needs the {STEP_PACKAGE} package (pip install 'smolmamba-cli[step]'; licensed "
            "CC BY-NC 4.0, non-commercial use only)"
        ) from None
    return sbt


def step_policy(sbt, pairs: int, policy_alpha: float) -> int:
    """The smallest stored STEP policy's n_max >= pairs at this alpha. A longer policy stays valid on
    fewer pairs (stopping early can only spend less of alpha); a missing one the package would
    synthesise in a subprocess that writes to stdout and takes minutes to hours, so it is asked for."""
    root = Path(sbt.__file__).parent / "policies"
    stored = []
    for d in root.glob(f"n_max_*_alpha_{policy_alpha}_shape_parameter_0.0_pnorm_False"):
        if (d / "policy_compressed.pkl").is_file():
            stored.append(int(d.name.split("_")[2]))
    fits = [n for n in stored if n >= pairs]
    if not fits:
        script = root.parent / "scripts" / "synthesize_general_step_policy.py"
        raise UserError(
            f"STEP has no stored policy for {pairs} pairs at alpha {policy_alpha:g} (alpha split over the "
            f"cells, halved for two sides; {STEP_PACKAGE} ships 200 and 500 pairs at 0.05): synthesise it "
            f"once with the package's script {script}, for n_max {pairs} and alpha {policy_alpha!r} (a minute "
            "of CPU at 200 pairs, growing as about n_max^2.3)"
        )
    return min(fits)


def _step(
    cells: dict, per_round: dict, rounds: int, alpha: float, seed: int, planned_trials: int | None
) -> tuple[dict, list[str]]:
    sbt = _step_module()
    cell_alpha = alpha / len(cells)
    out = {}
    for k, p in cells.items():
        pairs = len(p.base) if planned_trials is None else int(per_round[k].max()) * planned_trials
        # "ranking": two-sided at cell_alpha, each side's policy at cell_alpha / 2.
        n_max = step_policy(sbt, pairs, cell_alpha / 2)
        test = sbt.MirroredStepTest(
            sbt.Hypothesis.P0LessThanP1, n_max, cell_alpha, random_seed=seed, inference_mode="ranking"
        )
        r, decision = -1, UNDECIDED
        for base_ok, cand_ok, round_ in zip(p.base, p.cand, p.round):
            result = test.step(int(base_ok), int(cand_ok))
            if result.decision != sbt.Decision.FailToDecide:
                r = int(round_)
                decision = "candidate" if result.decision == sbt.Decision.AcceptAlternative else "baseline"
                break
        out[k] = CellResult(
            decision,
            r + 1 if r >= 0 else None,
            rounds,
            _used(per_round[k], r),
            _used(per_round[k], -1),
            None,
            None,
            None,
        )
    notes = [f"STEP tests each of the {len(cells)} cell(s) at alpha {cell_alpha:g} (Bonferroni: it gives no p)."]
    return out, notes


# --- planning by simulation -------------------------------------------------------------------------


@dataclass(frozen=True)
class Simulated:
    """A sequential sweep's operating characteristics from simulated sweeps: its Holm family of `cells` cells,
    the effect in the first and none in the others (as a sweep over horizons where one differs)."""

    sweeps: int
    cells: int
    power: float  # share of sweeps that decide the effect's cell for its side (the candidate when it is >= 0)
    wrong: float  # share that decide it for the other side
    family_error: float  # share that decide any null cell
    rollouts_expected: float  # mean rollouts of both models in the effect's cell until its decision (or budget)
    rollouts_budget: int  # of one cell
    sweep_rollouts_expected: float  # mean rollouts of the whole sweep, every cell
    mcnemar_power: float  # fixed-sample McNemar, Holm over the cells, on the whole budget, the same sweeps
    # The fewest rounds whose fixed-sample McNemar (Holm over the cells) reaches the sequential power, and its
    # rollouts in one cell (None: not within the budget).
    equal_power_rounds: int | None
    equal_power_rollouts: int | None


def simulate_outcomes(
    base_rate: float,
    effect: float,
    task_sd: float,
    base_sd: float,
    tasks: int,
    seeds: int,
    rounds: int,
    sweeps: int,
    rng: np.random.Generator,
    seed_sd: float = 0.0,
) -> tuple[np.ndarray, np.ndarray]:
    """Cumulative discordant counts b, c (sweeps, seeds, rounds) of simulated sweeps of one cell, per seed pair
    (the i-th seed of each model). Rates are in points: each task's baseline rate varies over tasks with sd
    `base_sd`, its candidate - baseline difference with sd `task_sd`, and each trained network (a model's seed)
    adds its own offset on every task, sd `seed_sd` (normal, clipped into [0, 100]); the two models' trials of
    a pair are independent given the task, as power.py takes them (shared init states can only help)."""
    p_base = (base_rate + rng.normal(0, base_sd, size=(sweeps, 1, tasks))) / 100
    p_cand = p_base + (effect + rng.normal(0, task_sd, size=(sweeps, 1, tasks))) / 100
    offset = rng.normal(0, seed_sd, size=(2, sweeps, seeds, 1)) / 100
    p_base, p_cand = np.clip(p_base + offset[0], 0, 1), np.clip(p_cand + offset[1], 0, 1)  # (sweeps, seeds, tasks)
    wb = p_base * (1 - p_cand)  # P(only the baseline succeeds)
    wc = p_cand * (1 - p_base)
    u = rng.random((sweeps, seeds, rounds, tasks))
    b = (u < wb[:, :, None, :]).sum(axis=3)
    c = ((u >= wb[:, :, None, :]) & (u < (wb + wc)[:, :, None, :])).sum(axis=3)
    return b.cumsum(axis=2), c.cumsum(axis=2)


def mcnemar_p(b: np.ndarray, c: np.ndarray) -> np.ndarray:
    """Elementwise McNemar's exact two-sided p (inference.mcnemar_p, vectorised; 1 without discordant pairs)."""
    from scipy.stats import binom

    return np.minimum(1.0, 2 * binom.cdf(np.minimum(b, c), b + c, 0.5))


def simulate(
    base_rate: float,
    effect: float,
    *,
    task_sd: float,
    base_sd: float = 0.0,
    tasks: int,
    seeds: int,
    rounds: int,
    cells: int = 1,
    alpha: float = 0.05,
    sweeps: int = 2000,
    seed: int = 0,
) -> Simulated:
    """The paired test's power and expected rollouts at this effect (points) in one of `cells` cells tested as
    one Holm family, the others null at the same baseline rates (the family a sequential sweep tests), and
    budget (`rounds` trials per task and seed), beside fixed-sample McNemar with Holm on the same sweeps."""
    check(alpha, "paired")
    if min(tasks, seeds, rounds, sweeps, cells) < 1:
        raise UserError("tasks, seeds, trials, cells and sweeps must be >= 1")
    if not 0 <= base_rate <= 100:
        raise ParamError("rates", f"must be percentages, got {base_rate}")
    rng = np.random.default_rng(seed)
    per_cell = [
        simulate_outcomes(
            base_rate, effect if i == 0 else 0.0, task_sd if i == 0 else 0.0, base_sd, tasks, seeds, rounds, sweeps, rng
        )
        for i in range(cells)
    ]
    b, c = (np.stack([counts[j].sum(axis=1) for counts in per_cell], axis=1) for j in (0, 1))  # (sweeps, cells, rounds)
    d = paired_decisions(b, c, alpha)
    per_round = 2 * tasks * seeds
    used = np.where(d.round >= 0, d.round + 1, rounds) * per_round  # (sweeps, cells)
    side = 1 if effect >= 0 else -1  # the right decision
    power = float((d.sign[:, 0] == side).mean())
    # (sweeps, rounds): McNemar on the first k rounds, Holm over the cells, rejects the effect's cell for its side.
    holm = holm_array(np.moveaxis(mcnemar_p(b, c), 1, 2))[..., 0]
    by_rounds = ((holm <= alpha) & (np.sign(c[:, 0] - b[:, 0]) == side)).mean(axis=0)
    reach = np.flatnonzero(by_rounds >= power)
    k = int(reach[0]) + 1 if len(reach) else None
    return Simulated(
        sweeps,
        cells,
        power,
        float((d.sign[:, 0] == -side).mean()),
        float((d.round[:, 1:] >= 0).any(axis=1).mean()),
        float(used[:, 0].mean()),
        rounds * per_round,
        float(used.sum(axis=1).mean()),
        float(by_rounds[-1]),
        k,
        None if k is None else k * per_round,
    )


def claim_rejections(
    claim: str,
    effect: float,
    seed_sd: float,
    *,
    base_rate: float,
    base_sd: float,
    tasks: int,
    seeds: int,
    rounds: int,
    alpha: float = 0.05,
    sweeps: int = 2000,
    seed: int = 0,
) -> float:
    """The share of simulated sweeps of one cell that the paired test of `claim` decides, where the architectures
    differ by `effect` points (0: equal, the type-I error) and each trained network adds its own offset, sd
    `seed_sd` points, on every task (simulate_outcomes; the difference does not vary over tasks)."""
    check(alpha, "paired", claim)
    rng = np.random.default_rng(seed)
    b, c = simulate_outcomes(base_rate, effect, 0.0, base_sd, tasks, seeds, rounds, sweeps, rng, seed_sd)
    return float((claim_decisions(b[:, None], c[:, None], alpha, claim).round[:, 0] >= 0).mean())
