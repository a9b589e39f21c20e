"""The README's every `smva` example, as a newcomer types it.

Each example line of the README's code blocks is classified in CASES (a new example fails
`test_every_example_is_classified` until it is), parse-checked against the command's own options, and
run where this machine can: on a copy of results.db.example (the default results.db of its directory),
or at tiny scale with the substitutions its case names (options appended, which override the
example's). The ones that need the hub run with the hub unreachable (a closed local port) and must stop
at once with their one-line error; the ones naming data this machine lacks likewise; the ones that need
a GPU, hours of simulation or a database server are parse-checked only, with the reason said."""

import glob
import os
import re
import shlex
import shutil
import sqlite3
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest
import typer.main

from smolmamba_cli.cli import app
from smolmamba_cli.fileio import cache_root
from smolmamba_cli.specs import parse_shard

ROOT = Path(__file__).resolve().parent.parent
README = (ROOT / "README.md").read_text()
EXAMPLE_DB = ROOT / "results.db.example"
SMVA = typer.main.get_command(app)
# What a run must never show: library chatter, hub retries, a traceback.
NOISE = ("No private macro file", "No CUDA runtime", "Retrying in", "Traceback")
SHELL = {"$seed": "0"}  # the README's `for seed in 0 1 2` loop, first pass
TINY = ("--preset", "tiny", "--steps", "2", "--batch-size", "2")
PAPER_VLM_MISSING = (
    "error: backbone HuggingFaceTB/SmolVLM2-500M-Video-Instruct is not available (not a local SmolVLM2 dir, "
    "not in the hub cache, hub unreachable): pass --vlm DIR"
)


def readme_examples() -> list[tuple[str, str]]:
    """(example, its code block): every code-block line starting with `smva `, with its continuation lines
    (after a backslash, or a usage line's indented `[...`), spaces collapsed, a trailing comment dropped."""
    out = []
    for block in re.findall(r"^```[^\n]*\n(.*?)^```", README, flags=re.M | re.S):
        previous = None
        for raw in block.replace("\\\n", " ").splitlines():
            line = re.sub(r"\s+#\s.*$", "", raw.strip())
            if line.startswith("smva "):
                out.append((" ".join(line.split()), block))
                previous = len(out) - 1
            elif previous is not None and raw[:1].isspace() and line.startswith(("[", "--")):
                out[previous] = (out[previous][0] + " " + " ".join(line.split()), block)
            else:
                previous = None
    return out


@dataclass(frozen=True)
class Case:
    """How an example is checked. kind:
    synopsis: a usage line: every --option it names is one of the command's; `run` (argv) is run too;
    run: run as written (plus `extra`), in a directory whose results.db is a copy of the example;
    tiny: the same at tiny scale, `extra` holding the substitutions, `before` run first;
    hub: needs the hub; with it unreachable, `message` is stderr's one line (exit 2);
    error: names data this machine lacks; `message` is stderr's one line (exit 2);
    robustness: needs LIBERO-PRO rollouts: exit 0 when the example has some, else the one-line `message`;
    parse: parse-checked only, `why` says why it does not run here."""

    kind: str
    extra: tuple[str, ...] = ()
    before: tuple[tuple[str, ...], ...] = ()
    files: tuple[str, ...] = ()  # globs, in the run's directory, that the run must leave
    message: str = ""
    run: tuple[str, ...] = ()
    why: str = ""


NO_PERTURBED = "error: no perturbed suite with rollouts of its base suite in the selection"
TRAIN_B0_TINY = ("train", "--mixer", "attention", "--seed", "0", *TINY, "--output", "runs/B0-tiny")

CASES: dict[str, Case] = {
    # `make demo` runs the quickstart whole (minutes in the simulator), as tests/test_quickstart.py does.
    "smva quickstart [...]": Case("synopsis"),
    "smva train --mixer attention --seed $seed --dataset HuggingFaceVLA/libero --output runs/B0-s$seed": Case(
        "hub", message=PAPER_VLM_MISSING
    ),
    "smva train --mixer mamba --seed $seed --dataset HuggingFaceVLA/libero --output runs/M1-s$seed": Case(
        "hub", message=PAPER_VLM_MISSING
    ),
    "smva sweep --checkpoints runs/B0-s0,runs/B0-s1,runs/B0-s2,runs/M1-s0,runs/M1-s1,runs/M1-s2 "
    "--horizons 1,25,50 --suites all --trials 10": Case("parse", why="7,200 rollouts of trained paper models"),
    "smva stats --paired": Case("run"),
    "smva plot --out figures": Case("run", files=("figures/*.png",)),
    "smva stats --paired --format latex --out tables.tex": Case("run", files=("tables.tex",)),
    "smva report --out report": Case("run", files=("report/report.html", "report/report.md")),
    "smva params [...]": Case("synopsis", run=("params", "--preset", "tiny", "--json")),
    "smva robot check CHECKPOINT --robot.type=TYPE [...]": Case("synopsis"),
    "smva robot check runs/M1-s0/checkpoints/last/pretrained_model --robot.type=smva_mock --inference rtc": Case(
        "error", message="error: checkpoint runs/M1-s0/checkpoints/last/pretrained_model does not exist"
    ),
    "smva robot import DATASET --model LABEL [...]": Case("synopsis"),
    "smva robot import rollout_b0 --model B0 --trial 0 --horizon 10 --labels b0.csv": Case(
        "error", message="error: no LeRobotDataset at rollout_b0 (meta/info.json missing)"
    ),
    "smva robot import rollout_m1 --model M1 --trial 0 --horizon 10 --labels m1.csv": Case(
        "error", message="error: no LeRobotDataset at rollout_m1 (meta/info.json missing)"
    ),
    "smva stats --sequential --baseline B0 --candidate M1 --suites robot:pick-up-the-cube": Case(
        "parse", why="needs the robot rollouts imported above (tests/test_robot_import.py runs the A/B)"
    ),
    "smva stats --paired --baseline B0 --candidate M1 --suites robot:pick-up-the-cube": Case(
        "parse", why="needs the robot rollouts imported above (tests/test_robot_import.py runs the A/B)"
    ),
    "smva train --mixer A|B --seed S [...]": Case("synopsis"),
    "smva params --policy pi05 --preset paper": Case("run", extra=("--preset", "tiny", "--no-flops")),
    "smva params --policy pi0 --preset paper --json": Case("run", extra=("--preset", "tiny", "--no-flops")),
    "smva train --policy pi05 --preset tiny --mixer mamba --action-mask none --mixer-direction bidirectional "
    "--seed 0 --steps 20 --batch-size 8": Case(
        "tiny", extra=("--steps", "2"), files=("outputs/train/PI05-none+M1bi_seed0/checkpoints/last",)
    ),
    "smva train --policy pi05 --mixer mamba --action-mask causal --seed 0 --init lerobot/pi05_base "
    "--dataset HuggingFaceVLA/libero": Case(
        "parse", why="pi0.5's 4B pretrained weights and LIBERO from the hub; tests/test_pi_init.py loads a local one"
    ),
    "smva runs [...]": Case("synopsis", run=("runs", "--json")),
    "smva train --mixer attention --seed 0": Case("hub", message=PAPER_VLM_MISSING),
    "smva train --mixer mamba --seed 0 --dataset /data/libero --vlm /models/SmolVLM2-500M-Video-Instruct": Case(
        "error",
        message="error: backbone /models/SmolVLM2-500M-Video-Instruct is not available (not a local SmolVLM2 "
        "dir, not in the hub cache, hub unreachable): pass --vlm DIR",
    ),
    "smva train --mixer mamba --seed 0 --resume": Case(
        "tiny",
        before=(("train", "--mixer", "mamba", "--seed", "0", *TINY),),
        extra=(*TINY, "--steps", "3"),
        files=("outputs/train/M1_seed0/checkpoints/000003/pretrained_model",),
    ),
    "smva train --mixer attention --seed 0 --preset tiny --steps 20 --batch-size 8": Case(
        "tiny", extra=("--steps", "2"), files=("outputs/train/B0_seed0/checkpoints/last",)
    ),
    "smva train --mixer mamba --seed 0 --wandb --wandb-project smva --wandb-entity my-team": Case(
        "parse", why="W&B online needs the network and an account"
    ),
    "smva train --mixer mamba --seed 0 --wandb --wandb-mode offline": Case(
        "tiny", extra=TINY, files=("outputs/train/M1_seed0/wandb/offline-run-*",)
    ),
    "smva train --mixer mamba --seed 0 --tensorboard tb": Case("tiny", extra=TINY, files=("tb/M1_seed0/events.*",)),
    "smva doctor [...]": Case("synopsis"),  # a minute to 20 in the simulator; tests/test_doctor.py
    "smva eval --checkpoint DIR --suite libero_object --horizon 25 [...]": Case("synopsis"),
    "smva sweep --checkpoints DIR[,DIR...] --horizons 1,25,50 [...]": Case("synopsis"),
    "smva sweep --checkpoints runs/B0-mw,runs/M1-mw --suites metaworld_easy --horizons 1,25,50 --trials 10": Case(
        "parse", why="needs B0/M1 trained on Meta-World"
    ),
    "smva record --benchmark metaworld --tasks button-press,drawer-close --episodes 10 --image-size 64 "
    "--out data/mw-demos": Case("parse", why="minutes in the simulator; tests/test_metaworld_record.py records 2"),
    "smva train --mixer mamba --seed 0 --preset tiny --dataset data/mw-demos --output runs/M1-mw": Case(
        # OWNER/NAME reads as a hub id (data/datasets.py), which is not cached here: the line needs the recording.
        "error",
        message="error: cannot open dataset data/mw-demos (revision default): not in the local cache, and "
        "HF_HUB_OFFLINE is set: pass a local dataset directory",
    ),
    "smva doctor --benchmark metaworld --tasks metaworld_easy": Case(
        "parse", why="minutes in the simulator; tests/test_metaworld_doctor.py runs two tasks"
    ),
    "smva stats --suites metaworld_mt50": Case(
        "parse", why="needs MT50 rollouts (the example database has LIBERO's); tests/test_metaworld_stats.py"
    ),
    "smva sweep --checkpoints ... --horizons 1,25,50 --suites all --trials 10 --shard-index $SLURM_ARRAY_TASK_ID "
    "--shards 16 --db postgresql+psycopg://user@db/smva": Case(
        "parse", why="a job array on a cluster; every task id of its #SBATCH --array must name a distinct shard"
    ),
    "smva sweep --engine ray --ray-address HEAD_IP:6379 --workers 64 --checkpoints runs/B0-s0,runs/M1-s0 "
    "--horizons 1,25,50 --db postgresql+psycopg://user@db/smva": Case(
        "parse", why="a Ray cluster of several machines and a PostgreSQL server (tests/test_engine_ray.py)"
    ),
    'smva sweep --engine ray --ray-address "$head:6379" --workers 60 --checkpoints ... --horizons 1,25,50 '
    "--suites all --trials 10 --db postgresql+psycopg://user@db/smva": Case(
        "parse", why="a SLURM job starting a Ray cluster on its nodes"
    ),
    # tests/test_estimate.py runs dry runs of the tiny checkpoints
    "smva sweep --dry-run --checkpoints runs/B0-s0,runs/M1-s0 --horizons 1,25,50 --suites libero_object "
    "--workers 2": Case("error", message="error: checkpoint runs/B0-s0 does not exist"),
    "smva protocols [...]": Case("synopsis", run=("protocols",)),
    "smva stats --protocol ID ...": Case("synopsis", run=("stats", "--protocol", "{protocol}")),
    "smva suites [...]": Case("synopsis", run=("suites", "--json")),
    "smva sweep --checkpoints runs/M1-s0/checkpoints/last/pretrained_model,runs/B0-s0/checkpoints/last/"
    "pretrained_model --suites all,pro:all --horizons 1,25,50 --trials 10 --db postgresql+psycopg://user@db/smva": Case(
        "parse", why="trained paper models, 52,200 rollouts, a PostgreSQL server"
    ),
    "smva stats --robustness --db postgresql+psycopg://user@db/smva [...]": Case(
        "robustness",
        run=("stats", "--robustness", "--baseline", "B0", "--candidate", "M1", "--seed", "0"),
        message=NO_PERTURBED,
    ),
    "smva stats --robustness --format latex --out robustness.tex": Case(
        "robustness", message=NO_PERTURBED, files=("robustness.tex",)
    ),
    "smva plot --robustness --out figures/": Case(
        "robustness", message=NO_PERTURBED, files=("figures/robustness_drop.png",)
    ),
    "smva stats --robustness [...]": Case("synopsis"),
    "smva stats --sequential [...]": Case("synopsis", run=("stats", "--sequential", "--json")),
    "smva stats --by-delay [...]": Case("synopsis", run=("stats", "--by-delay", "--paired", "--json")),  # sync only
    "smva stats --compute [...]": Case("synopsis", run=("stats", "--compute", "--json")),  # nulls: no measurements
    "smva stats [...]": Case(
        "synopsis", run=("stats", "--paired", "--interaction", "1,50", "--by-suite", "--resamples", "200", "--json")
    ),
    "smva power [...]": Case("synopsis", run=("power", "--horizon", "50", "--effect", "5")),
    "smva power --rates 54,62 [...]": Case(
        "synopsis", run=("power", "--rates", "54,62", "--task-sd", "8", "--seed-sd", "2")
    ),
    "smva plot [...]": Case("synopsis", run=("plot", "--per-task", "--out", "figures"), files=("figures/*.png",)),
    "smva plot --loss DIR[,DIR...] [...]": Case("synopsis"),  # tests/test_train.py
    "smva plot --robustness [...]": Case("synopsis"),
    "smva plot --frontier [...]": Case("synopsis"),  # the example has no FLOP counts; tests/test_compute.py
    "smva probe --checkpoints DIR[,DIR...] --dataset REPO_OR_PATH [...]": Case("synopsis"),
    "smva train --mixer attention --seed 0 --preset tiny --steps 20 --batch-size 8 --output runs/B0-tiny": Case(
        "tiny", extra=("--steps", "2"), files=("runs/B0-tiny/checkpoints/last",)
    ),
    "smva probe --checkpoints runs/B0-tiny --dataset ~/.cache/smva/tiny-libero-v2 --plot probe.png": Case(
        "tiny", before=(TRAIN_B0_TINY,), extra=("--frames-per-episode", "2", "--resamples", "200"), files=("probe.png",)
    ),
    "smva report [...]": Case("synopsis"),
    "smva import csv FILE": Case(
        "tiny",  # FILE: an export of the example, into a directory with no database yet
        before=(("export", "csv", "--db", str(EXAMPLE_DB), "--out", "FILE"),),
        files=("results.db",),
    ),
    "smva export csv [...]": Case("synopsis", run=("export", "csv", "--out", "rollouts.csv")),
    "smva export rollouts --format A|B [...]": Case(
        "synopsis", run=("export", "rollouts", "--format", "jsonl", "--out", "rollouts.jsonl")
    ),
    "smva export stats --format A|B [...]": Case(
        "synopsis", run=("export", "stats", "--format", "json", "--out", "stats.json")
    ),
    "smva db upgrade [...]": Case("synopsis", run=("db", "current")),
}


def key(example: str) -> str:
    """A usage line is known by what precedes its first `[`, alternatives `a|b|...` as `A|B` (its options
    are checked against the command's whatever they are); any other example by its whole text."""
    if " [" not in example:
        return example
    return re.sub(r"\S+\|\S+", "A|B", example.split(" [", 1)[0]) + " [...]"


EXAMPLES = readme_examples()
RUNS = [
    e for e, _ in EXAMPLES if key(e) in CASES and (CASES[key(e)].kind not in ("synopsis", "parse") or CASES[key(e)].run)
]


def test_every_example_is_classified():
    examples = {key(e) for e, _ in EXAMPLES}
    assert not examples - set(CASES), "README examples without a case here: add them to CASES"
    assert not set(CASES) - examples, "cases of examples the README no longer has: remove them"


def _command(argv: list[str]):
    """The click command `argv` names (following groups) and the rest of argv."""
    command, path = SMVA, ["smva"]
    while hasattr(command, "commands") and argv and argv[0] in command.commands:
        path.append(argv[0])
        command = command.commands[argv.pop(0)]
    return command, " ".join(path), argv


def _shell(example: str) -> list[str]:
    """argv as the shell would give it: the README's variables set, ~ expanded (to the smva cache when
    SMVA_CACHE moves it)."""
    for var, value in SHELL.items():
        example = example.replace(var, value)
    example = example.replace("~/.cache/smva", str(cache_root()))
    return [os.path.expanduser(word) for word in shlex.split(example)][1:]


@pytest.mark.parametrize("example", [e for e, _ in EXAMPLES], ids=[e[5:70] for e, _ in EXAMPLES])
def test_every_example_parses(example):
    case = CASES.get(key(example))
    if case is None:
        pytest.fail(f"not classified: {example}")
    if case.kind == "synopsis" or " [" in example:  # usage lines: each option named is one of the command's
        for part in re.split(r"\s\|\s(?=smva )", example):
            command, name, _ = _command(part.split()[1:])
            known = {opt for p in command.params for opt in (*p.opts, *p.secondary_opts)} | {"--help"}
            # A dotted argument (--robot.type=...) is lerobot's, passed through by `smva robot`.
            unknown = sorted(set(re.findall(r"--[a-z][\w-]*(?![\w.-])", part)) - known)
            assert not unknown, f"`{name}` has no {', '.join(unknown)}"
        return
    block = next(b for e, b in EXAMPLES if e == example)
    array = re.search(r"#SBATCH --array=(\d+)-(\d+)", block)
    ids = range(int(array[1]), int(array[2]) + 1) if array else [None]
    shards = set()
    for task_id in ids:  # a job array: every task id the scheduler gives
        line = example if task_id is None else example.replace("$SLURM_ARRAY_TASK_ID", str(task_id))
        command, name, rest = _command(_shell(line))
        params = command.make_context(name, rest).params  # click's own parse: unknown options, types, required
        if task_id is not None:
            shards.add(parse_shard(params.get("shard"), params.get("shard_index"), params.get("shards")))
    if array:  # the array's task ids name every shard once
        (count,) = {n for _, n in shards}
        assert shards == {(i, count) for i in range(1, count + 1)} and len(ids) == count, shards


def _example_protocol() -> str:
    with sqlite3.connect(f"file:{EXAMPLE_DB}?mode=ro", uri=True) as conn:
        (protocol,) = conn.execute("SELECT DISTINCT protocol_id FROM rollouts").fetchone()
    return str(protocol)


def _has_perturbed_rollouts() -> bool:
    from smolmamba_cli.libero.suites import BASE_SUITES

    with sqlite3.connect(f"file:{EXAMPLE_DB}?mode=ro", uri=True) as conn:
        suites = {s for (s,) in conn.execute("SELECT DISTINCT suite FROM rollouts")}
    return bool(suites - set(BASE_SUITES))


def _smva(argv, cwd: Path, env: dict) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "smolmamba_cli", *argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=600
    )


@pytest.mark.slow  # a process each: 3 to 8 minutes in all on 2 shared cores
@pytest.mark.parametrize("example", RUNS, ids=[e[5:70] for e in RUNS])
def test_example_runs(example, tmp_path, request):
    case = CASES[key(example)]
    env = {k: v for k, v in os.environ.items() if k != "SMVA_DB"}
    if case.kind == "hub":
        env = {k: v for k, v in env.items() if k != "HF_HUB_OFFLINE"}
        env.update(HF_ENDPOINT="http://127.0.0.1:9", HF_HOME=str(tmp_path / "hf"))
    else:
        env["HF_HUB_OFFLINE"] = "1"
    if case.kind in ("run", "synopsis", "robustness"):
        shutil.copy(EXAMPLE_DB, tmp_path / "results.db")
    if case.kind == "tiny":
        request.getfixturevalue("tiny_root")  # the tiny dataset, recorded once into the smva cache
    for argv in case.before:
        r = _smva(argv, tmp_path, env)
        assert r.returncode == 0, r.stderr
    if case.run:
        argv = [a.replace("{protocol}", _example_protocol()) for a in case.run]
    else:
        argv = _shell(example) + list(case.extra)
    r = _smva(argv, tmp_path, env)
    noise = [n for n in NOISE if n in r.stderr]
    assert not noise, r.stderr
    expect_error = case.kind in ("hub", "error") or (case.kind == "robustness" and not _has_perturbed_rollouts())
    if expect_error:
        assert r.returncode == 2 and len(r.stderr.splitlines()) == 1, r.stderr
        assert r.stderr.startswith(case.message), r.stderr
        assert not (tmp_path / "results.db").exists() or case.kind == "robustness"
        return
    assert r.returncode == 0, r.stderr
    assert r.stdout.strip() or case.files, "no output"
    for pattern in case.files:
        assert glob.glob(str(tmp_path / pattern)), f"{pattern} not written"
