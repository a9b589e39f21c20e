"""`smva report`: everything the database knows about the experiment, gathered for one shareable page.

`build` reads the store once, writes the figures as PNG files into the output dir and returns a
report.document.Report: the tables `smva stats` prints for the same selection (report.inference's
summary_tables: the paper's two, the paired tests, the pooled rates), the figures, the warnings
`smva stats` gives, the protocols and software versions the rollouts and runs were made under, and for
the tables and each figure the command that reproduces it. report.html and report.markdown draw it;
`write` writes both (the renderers know nothing of this module).
"""

from __future__ import annotations

import dataclasses
import datetime as dt
import shlex
from collections import Counter
from pathlib import Path

from ..analysis.spec import InferenceSpec
from ..errors import UserError, param
from . import html, markdown
from .document import Figure, Listing, Report, Section

HTML_FILE = "report.html"
MARKDOWN_FILE = "report.md"


@dataclasses.dataclass(frozen=True)
class ReportOptions:
    db: str | None = None
    models: list[str] | None = None
    protocol: int | None = None  # the rollouts of one protocol (all when None: they must pool)
    baseline: str = "B0"
    candidate: str = "M1"
    candidates: list[str] | None = None  # instead of candidate: several, each against the baseline
    spec: InferenceSpec = InferenceSpec()  # its seed is fixed: a report is reproducible
    title: str = "SmolVLA action experts on LIBERO: attention vs Mamba-1"


def _cmd(*args) -> str:
    return shlex.join(str(a) for a in args)


def _selection(opts: ReportOptions, db: str) -> list[str]:
    models = ["--models", ",".join(opts.models)] if opts.models else []
    return ["--db", db, *models] + (["--protocol", str(opts.protocol)] if opts.protocol is not None else [])


def _inference_args(spec: InferenceSpec) -> list:
    """The flags of `smva stats` that give this spec: the bootstrap and the interval where not the default."""
    default = InferenceSpec()
    args = ["--resamples", spec.resamples, "--ci", spec.level, "--seed", spec.seed]
    args += ["--bootstrap", spec.bootstrap] if spec.bootstrap != default.bootstrap else []
    return args + (["--interval", spec.interval] if spec.interval != default.interval else [])


def _versions(versions: dict | None) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted((versions or {}).items())) or "not recorded"


def _protocols(store, counts: dict[int, int]) -> Listing:
    rows = []
    for p in store.protocols():
        if not counts.get(p.id):
            continue
        if p.fingerprint == "unknown":
            rows.append(
                [str(p.id), f"{counts[p.id]:,}", "not recorded (rollouts from before protocols were kept)", "", "", ""]
            )
            continue
        steps = ", ".join(f"{s} {n}" for s, n in sorted((p.max_steps or {}).items()))
        rows.append(
            [
                str(p.id),
                f"{counts[p.id]:,}",
                _versions(p.versions),
                steps or "",
                f"{p.camera_size or '?'} px, {p.policy_dtype or '?'}, {p.precision or '?'}, {p.device or '?'}",
                f"{p.noise_scheme or '?'} (seed {p.noise_seed})" if p.noise_scheme else "",
            ]
        )
    return Listing(
        "Evaluation protocols of the rollouts",
        ["id", "rollouts", "versions", "step limits", "camera, dtype, precision, device", "noise"],
        rows,
    )


def _runs(runs) -> Listing:
    rows = [
        [
            r.label,
            str(r.seed),
            r.mixer or "",
            r.status,
            "" if r.steps is None else f"{r.steps:,}",
            "" if r.trainable_params is None else f"{r.trainable_params:,}",
            r.dataset or "",
            _versions(r.versions),
        ]
        for r in runs
    ]
    return Listing(
        "Runs (training)", ["model", "seed", "mixer", "status", "steps", "trainable", "dataset", "versions"], rows
    )


def _output_dir(checkpoint: str | None) -> Path | None:
    """A run's training output dir from its checkpoint (DIR/checkpoints/NNNNNN/pretrained_model)."""
    if not checkpoint:
        return None
    path = Path(checkpoint)
    return path.parents[2] if path.name == "pretrained_model" and len(path.parents) > 2 else path


def _loss_figure(runs, out: Path) -> Figure | None:
    from ..training.log import LOG_NAME, plot_loss_curves, read_log

    logged = []
    for r in runs:
        d = _output_dir(r.checkpoint)
        if d is not None and (d / LOG_NAME).is_file() and any("loss" in x for x in read_log(d)):
            logged.append((f"{r.label} seed {r.seed}", d))
    if not logged:
        return None
    longest = max(len(read_log(d)) for _, d in logged)
    smooth = 50 if longest >= 500 else 0  # a paper-length run is noisy; a short one shows every step
    name = "training_loss.png"
    plot_loss_curves([d for _, d in logged], out / name, labels=[n for n, _ in logged], smooth=smooth)
    return Figure(
        name,
        "Training loss",
        _cmd("smva", "plot", "--loss", ",".join(str(d) for _, d in logged), "--smooth", smooth, "--out", out),
    )


def _probe_figures(store, runs, models: list[str] | None, out: Path, db: str) -> list[Figure]:
    from ..analysis.probe import curves_from_records, plot_curves

    groups: dict[tuple[str, str], list] = {}
    for rec in store.probe_rows(models=models):
        groups.setdefault((rec.dataset, rec.split), []).append(rec)
    checkpoints = {(r.label, r.seed): r.checkpoint for r in runs}
    figures = []
    for i, ((dataset, split), recs) in enumerate(sorted(groups.items())):
        name = f"probe_{i + 1}.png"
        title = f"Chunk error vs position on {Path(dataset).name}, episodes {split}"
        plot_curves(curves_from_records(recs), out / name, title + " (shaded: bootstrap CI)")
        models = sorted({(r.model, r.seed) for r in recs})
        ckpts = ",".join(checkpoints.get(m) or f"<checkpoint of {m[0]} seed {m[1]}>" for m in models)
        first = recs[0]
        figures.append(
            Figure(
                name,
                title,
                _cmd(
                    "smva",
                    "probe",
                    "--db",
                    db,
                    "--checkpoints",
                    ckpts,
                    "--dataset",
                    dataset,
                    "--episodes",
                    split,
                    "--samples",
                    first.samples,
                    "--seed",
                    first.probe_seed,
                    "--plot",
                    out / name,
                ),
            )
        )
    return figures


def _delay_section(opts: ReportOptions, db: str, pair: tuple[str, str] | None) -> Section | None:
    """The delay tables of `smva stats --by-delay` when the selected runs have rollouts off the default slice
    (sync at d = 0); None when they have none."""
    from ..analysis.delays import analyse_delays
    from ..analysis.selection import Selection, select_records

    records, _ = select_records(
        opts.db, Selection(models=opts.models, protocol=opts.protocol, delays=None, executions=None)
    )
    if all(r.execution == "sync" and r.delay == 0 for r in records):
        return None
    from .delays import delay_tables

    analysis = analyse_delays(records, opts.spec, pair=pair)
    versus = ["--paired", "--baseline", pair[0], "--candidate", pair[1]] if pair else []
    command = _cmd("smva", "stats", "--by-delay", *_selection(opts, db), *versus, *_inference_args(opts.spec))
    return Section("Inference delay", delay_tables(analysis, opts.spec.level), command)


def build(opts: ReportOptions, out: Path) -> Report:
    """Read the database, write the figures into `out`, and return what the page shows."""
    from ..analysis.compute import run_chunk_sizes
    from ..analysis.selection import Selection, select_records
    from ..analysis.stats import summarize
    from ..results.connection import display_url
    from ..results.store import Store
    from . import figures as success_figures
    from .compute import compute_section
    from .heatmap import PER_TASK_FILE, plot_per_task
    from .inference import summary_tables

    with Store(opts.db, read_only=True) as store:
        db = display_url(store.url)
        runs = [r for r in store.runs() if not opts.models or r.label in opts.models]
        # The selection of `smva stats` and `smva plot` (the four base suites), so that the commands
        # printed under the tables and figures give them again.
        records, others = select_records(opts.db, Selection(models=opts.models, protocol=opts.protocol))
        try:  # only now: a refused report leaves nothing behind
            out.mkdir(parents=True, exist_ok=True)
        except OSError as exc:
            raise UserError(f"cannot create {out}: {exc.strerror}") from None
        present = {r.model for r in records}
        candidates = opts.candidates or [opts.candidate]
        compared = (opts.baseline, *candidates) if {opts.baseline, *candidates} <= present else None
        summary = summarize(records, opts.spec, models=opts.models, pair=compared)
        sel = _selection(opts, db)
        versus = ["--baseline", opts.baseline]
        versus += ["--candidates", ",".join(candidates)] if opts.candidates else ["--candidate", opts.candidate]
        pair_args = ["--paired", *versus] if compared else []
        stats_args = [
            "smva",
            "stats",
            *sel,
            *pair_args,
            *_inference_args(opts.spec),
        ]
        plot_cmd = _cmd("smva", "plot", *sel, *(versus if compared else []), "--per-task", "--out", out)
        # `smva plot`'s figures: one gap labelled, several candidates' lines alone.
        success_figures.write_figures(summary, out, compared if compared and len(compared) == 2 else None)
        plot_per_task(summary, store.task_names(), out / PER_TASK_FILE, compared)
        figs = [
            Figure(success_figures.OVERALL_FILE, "Success rate vs execution horizon", plot_cmd),
            Figure(success_figures.SUITES_FILE, "Success rate vs execution horizon, per suite", plot_cmd),
            Figure(PER_TASK_FILE, "Success per task", plot_cmd),
        ]
        loss = _loss_figure(runs, out)
        figs += ([loss] if loss else []) + _probe_figures(store, runs, opts.models, out, db)
        counts = Counter(r.protocol_id for r in records)  # the protocols of the reported rollouts only
        notes = []
        if others:
            notes.append(
                f"The database also holds {len(others)} other suite(s) ({', '.join(others)}), left out as "
                "`smva stats` leaves them out: these tables are the paper's, over its four base suites. "
                f"`{_cmd('smva', 'stats', '--robustness', '--db', db)}` compares the LIBERO-PRO ones with "
                "their base suites."
            )
        if compared is None:
            named, both, which = (
                (f"{opts.baseline} and {opts.candidate}", "both", "two of them")
                if not opts.candidates
                else (f"{opts.baseline}, {', '.join(candidates)}", "all", "them")
            )
            notes.append(
                f"No paired comparison: {named} are not {both} in the data "
                f"(models: {', '.join(summary.models)}); choose {which} with {param('baseline')} and "
                f"{param('candidates' if opts.candidates else 'candidate')}."
            )
        return Report(
            title=opts.title,
            source=db,
            generated=dt.datetime.now(dt.UTC).strftime("%Y-%m-%d %H:%M UTC"),
            tables=summary_tables(summary),
            tables_command=_cmd(*stats_args),
            markdown_command=_cmd(*stats_args, "--format", "markdown"),
            latex_command=_cmd(*stats_args, "--format", "latex", "--out", "tables.tex"),
            figures=figs,
            warnings=list(summary.warnings),
            provenance=[_protocols(store, counts), _runs(runs)],
            notes=notes,
            sections=[
                s
                for s in (
                    _delay_section(opts, db, compared if compared and len(compared) == 2 else None),
                    compute_section(
                        records,
                        out,
                        opts.models,
                        _cmd("smva", "stats", "--compute", *sel),
                        _cmd("smva", "plot", "--frontier", *sel, "--out", out),
                        run_chunk_sizes(runs),
                    ),
                )
                if s
            ],
        )


def write(opts: ReportOptions, out: str | Path) -> tuple[Path, Path]:
    """report.html (self-contained: images inline) and report.md (+ its PNGs) into `out`."""
    from ..fileio import atomic_text

    out = Path(out).expanduser()
    report = build(opts, out.absolute())
    paths = []
    for name, render in ((HTML_FILE, html.render), (MARKDOWN_FILE, markdown.render)):
        with atomic_text(out / name) as f:
            f.write(render(report, out))
        paths.append(out / name)
    return paths[0], paths[1]
