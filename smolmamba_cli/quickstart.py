"""`smva quickstart`: the whole pipeline at toy scale, offline on the CPU, in a few minutes.

Records a tiny LIBERO-shaped dataset in the real simulator (cached), trains tiny random policies briefly
(B0 and M1 by default; any set of registered mixers), sweeps a small grid of real LIBERO rollouts into the
database, then a small grid of inference delays (naive and RTC execution, d = 0 and 2 at one N), probes
each policy's chunk error on the dataset's frames, summarises it all and writes the report page. Labels
are the mixers' run labels with a `-tiny` suffix (B0-tiny, M1-tiny, MLP-tiny, ...) so a demo never mixes
with the real experiment's runs.
"""

from __future__ import annotations

import dataclasses
from pathlib import Path

from .errors import UserError, param
from .experts import LABELS, mixer_name
from .training.options import TrainOptions, last_checkpoint
from .training.train import train

DEFAULT_MIXERS = ("attention", "mamba")  # B0 and M1, the study's pair
SUFFIX = "-tiny"
LOG_FILE = "quickstart.log"  # in the output dir: what the libraries write (encoder, simulator, warnings)
RESAMPLES = 1000  # bootstrap resamples: plenty for toy numbers
REAL_EXPERIMENT = """\
The real experiment (GPU box; LIBERO datasets and SmolVLM2 weights from the hub):
  for s in 0 1 2; do
    smva train --mixer attention --seed $s --output runs/B0-s$s
    smva train --mixer mamba     --seed $s --output runs/M1-s$s
  done
  smva sweep --checkpoints runs/B0-s0,runs/B0-s1,runs/B0-s2,runs/M1-s0,runs/M1-s1,runs/M1-s2 --horizons 1,25,50
  smva stats --paired && smva plot --per-task && smva report --out report"""


@dataclasses.dataclass(frozen=True)
class QuickstartOptions:
    db: str | None = None
    output: Path = Path("outputs/quickstart")
    steps: int = 30
    batch_size: int = 8
    suite: str = "libero_object"
    tasks: tuple[int, ...] = (0, 1)
    horizons: tuple[int, ...] = (1, 50)
    trials: int = 2
    max_steps: int = 30
    probe_frames: int = 2  # per episode of the tiny dataset (2 episodes), one noise sample each
    mixers: tuple[str, ...] = DEFAULT_MIXERS  # registered names or labels, as `smva train --mixer` takes
    # The delay grid (issue 21): these delays at one N, naive and rtc; () runs none. N=25 leaves room for d + N
    # within the tiny policies' chunk of 50.
    delays: tuple[int, ...] = (0, 2)
    delay_horizon: int = 25
    delay_executions: tuple[str, ...] = ("naive", "rtc")


def models(mixers) -> dict[str, str]:
    """Label -> mixer name for the named mixers, in their order ('mlp' -> 'MLP-tiny': 'mlp'); an unknown
    or repeated mixer, or fewer than two (the run compares a pair), is a UserError."""
    out: dict[str, str] = {}
    for mixer in mixers:
        name = mixer_name(mixer)  # its one-line error lists the registered names
        label = LABELS[name] + SUFFIX
        if label in out:
            raise UserError(f"{param('mixers')} names {name} twice")
        out[label] = name
    if len(out) < 2:
        raise UserError(f"{param('mixers')} needs at least two mixers (a baseline and a candidate), got {len(out)}")
    return out


def pair(labels: list[str]) -> tuple[str, str]:
    """The paired comparison of two or more labels: B0 against M1 when both run; else B0 (or the first
    named) against the first other."""
    base, cand = LABELS["attention"] + SUFFIX, LABELS["mamba"] + SUFFIX
    baseline = base if base in labels else labels[0]
    others = [label for label in labels if label != baseline]
    return baseline, cand if cand in others else others[0]


def train_models(opts: QuickstartOptions, log=print) -> dict[str, Path]:
    """A tiny checkpoint per mixer; a finished one from an earlier quickstart is reused."""
    checkpoints = {}
    for label, mixer in models(opts.mixers).items():
        out = (opts.output / label).absolute()
        done = last_checkpoint(out)
        if done is None:
            log(f"training {label} ({mixer} mixer): {opts.steps} steps of batch {opts.batch_size}")
            result = train(
                TrainOptions(
                    mixer=mixer,
                    seed=0,
                    name=label,
                    steps=opts.steps,
                    batch_size=opts.batch_size,
                    output=out,
                    preset="tiny",
                    db=opts.db,
                )
            )
            log(f"  final loss {result.final_loss:.4f}")
        else:
            log(f"{label}: reusing {done}")
        checkpoints[label] = out
    return checkpoints


@dataclasses.dataclass(frozen=True)
class QuickstartResult:
    summary: object  # stats.Summary of the quickstart's rollouts
    probes: list  # evaluation.probe.ProbeResult per model
    report: Path  # the HTML page


def run(opts: QuickstartOptions, log=print, on_start=None, on_rollout=None) -> QuickstartResult:
    """Train, sweep, probe, write the report; return the summary, the probe curves and the report's path."""
    from .analysis.spec import InferenceSpec
    from .analysis.stats import summarize
    from .data.tiny_dataset import build_tiny_dataset
    from .evaluation.probe import probe_checkpoints
    from .evaluation.spec import SweepSpec
    from .evaluation.sweep import prepare, run_sweep

    # Cheap checks first: a bad suite or task fails before minutes of recording and training.
    from .libero.env import suite_tasks
    from .report.page import ReportOptions, write
    from .results.store import Store

    suite_tasks(opts.suite, list(opts.tasks))
    labels = list(models(opts.mixers))
    compared = pair(labels)
    log("recording the tiny LIBERO dataset (once; cached)")
    dataset = build_tiny_dataset()
    checkpoints = train_models(opts, log)
    paths = list(checkpoints.values())
    spec = SweepSpec(
        checkpoints=paths,
        suites=(opts.suite,),
        task_ids=opts.tasks,
        horizons=opts.horizons,
        trials=opts.trials,
        max_steps=opts.max_steps,
    )
    prepare(spec)
    delayed = (
        dataclasses.replace(spec, horizons=(opts.delay_horizon,), delays=opts.delays, executions=opts.delay_executions)
        if opts.delays
        else None
    )
    if delayed is not None:
        prepare(delayed)  # an impossible cell stops here, before the sweep
    log(
        f"sweeping {opts.suite} tasks {list(opts.tasks)} at N={list(opts.horizons)}, {opts.trials} trials, "
        f"at most {opts.max_steps} steps each"
    )
    with Store(opts.db) as store:
        run_sweep(store, spec, on_start=on_start, on_rollout=on_rollout)
        if delayed is not None:
            log(
                f"sweeping inference delays d={list(opts.delays)} at N={opts.delay_horizon}, "
                f"{' and '.join(opts.delay_executions)} execution"
            )
            run_sweep(store, delayed, on_start=on_start, on_rollout=on_rollout)
    log(f"probing the chunk error of each policy on {opts.probe_frames} frames per episode of the tiny dataset")
    probes = list(
        probe_checkpoints(
            opts.db,
            [str(p) for p in paths],
            str(dataset),
            frames_per_episode=opts.probe_frames,
            samples=1,
            resamples=RESAMPLES,
            log=lambda msg: log(f"  {msg}"),
        )
    )
    with Store(opts.db, read_only=True) as store:
        records = store.records(models=labels, delays=[0], executions=["sync"])  # the tables' slice
    inference = InferenceSpec(resamples=RESAMPLES)
    summary = summarize(records, inference, models=labels, pair=compared)
    log("writing the report")
    html, _ = write(
        ReportOptions(
            db=opts.db,
            models=labels,
            baseline=compared[0],
            candidate=compared[1],
            spec=inference,
            title="smva quickstart (toy scale: the numbers mean nothing)",
        ),
        opts.output / "report",
    )
    return QuickstartResult(summary, probes, html)
