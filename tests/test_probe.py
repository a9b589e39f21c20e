"""smolmamba_cli.analysis.probe on errors known by construction, and `smva probe` end to end at the tiny preset."""

from __future__ import annotations

import numpy as np
import pytest
from typer.testing import CliRunner

from smolmamba_cli.analysis.inference import bootstrap_ci
from smolmamba_cli.analysis.probe import (
    METRICS,
    chunk_starts,
    curve_rows,
    curves_from_records,
    frame_errors,
    plot_curves,
    position_curves,
)
from smolmamba_cli.cli import app
from smolmamba_cli.errors import UserError
from smolmamba_cli.results.store import Store
from smolmamba_cli.specs import parse_episodes

H, D = 50, 7


def demonstrations(frames=6, seed=0):
    """(F, H, 7) chunks with gripper values of +-1, like LIBERO's."""
    rng = np.random.default_rng(seed)
    target = rng.uniform(-1, 1, (frames, H, D))
    target[..., 6] = rng.choice([-1.0, 1.0], (frames, H))
    return target


def fake_policy(target, samples=1):
    """Predicts the demonstration exactly, except: translation +0.2 at position 3 (every frame and sample),
    rotation + 0.1 * sample at position 17, the gripper's sign flipped at position 40, and translation
    + 0.1 * frame at position 49. Returns (F, K, H, 7)."""
    pred = np.repeat(target[:, None], samples, axis=1).copy()
    pred[:, :, 3, 0:3] += 0.2
    pred[:, :, 17, 3:6] += 0.1 * np.arange(samples)[None, :, None]
    pred[:, :, 40, 6] *= -1
    pred[:, :, 49, 0:3] += 0.1 * np.arange(len(target))[:, None, None]
    return pred


def test_errors_are_exact_where_the_prediction_is_off_and_zero_elsewhere():
    target = demonstrations()
    samples = 3
    err = frame_errors(fake_policy(target, samples), target)
    assert set(err) == set(METRICS) and all(v.shape == (6, H) for v in err.values())
    expected = {m: np.zeros((6, H)) for m in METRICS}
    expected["gripper_agreement"] += 1
    expected["mse_translation"][:, 3] = 0.2**2
    expected["mse_rotation"][:, 17] = np.mean((0.1 * np.arange(samples)) ** 2)  # averaged over the samples
    expected["mse_gripper"][:, 40] = 2.0**2  # -1 vs +1
    expected["gripper_agreement"][:, 40] = 0
    expected["mse_translation"][:, 49] = (0.1 * np.arange(6)) ** 2
    for m in METRICS:
        np.testing.assert_allclose(err[m], expected[m], atol=1e-12, err_msg=m)


def test_curves_mean_over_frames_with_the_shared_bootstrap():
    target = demonstrations()
    curves = position_curves(frame_errors(fake_policy(target), target), resamples=2_000, seed=5)
    t = curves["mse_translation"]
    assert t.frames == 6 and t.value.shape == (H,)
    assert t.value[3] == pytest.approx(0.04) and t.value[49] == pytest.approx(np.mean((0.1 * np.arange(6)) ** 2))
    assert t.value[[0, 10, 48]].tolist() == [0, 0, 0]
    # Constant columns have a degenerate CI; a varying one gets inference.bootstrap_ci's interval exactly.
    assert (t.ci_low[3], t.ci_high[3]) == pytest.approx((0.04, 0.04))
    per_frame = (0.1 * np.arange(6)) ** 2
    expected = bootstrap_ci(per_frame, 2_000, 0.95, np.random.default_rng(5))
    assert (t.ci_low[49], t.ci_high[49]) == pytest.approx(expected)
    assert t.ci_low[49] < t.value[49] < t.ci_high[49]
    g = curves["gripper_agreement"]
    assert g.value[40] == 0 and g.value[39] == 1


def test_one_sample_predictions_and_shape_errors():
    target = demonstrations(frames=2)
    assert frame_errors(target, target)["mse_rotation"].shape == (2, H)  # (F, H, D): one sample
    with pytest.raises(ValueError, match="do not match"):
        frame_errors(target[:, :10], target)
    with pytest.raises(UserError, match="resamples"):
        position_curves(frame_errors(target, target), resamples=0)


def test_parse_episodes():
    assert parse_episodes("40-49", 50) == list(range(40, 50))
    assert parse_episodes("last:3", 10) == [7, 8, 9]
    assert parse_episodes("3,1, 5-6", 10) == [1, 3, 5, 6]
    assert parse_episodes("all", 4) == parse_episodes(None, 4) == [0, 1, 2, 3]
    for bad, msg in (("40-50", "not within 0-49"), ("9-3", "not within"), ("x", "malformed"), ("last:0", "has 50")):
        with pytest.raises(UserError, match=msg):
            parse_episodes(bad, 50)


def test_chunk_starts_keep_whole_chunks_inside_their_episode():
    # Episodes [0, 100), [100, 130) (too short for 50), [130, 200).
    starts = chunk_starts([0, 100, 130], [100, 130, 200], [0, 1, 2], 3, 50)
    assert starts == [0, 25, 50, 130, 140, 150]
    assert chunk_starts([0], [50], [0], 4, 50) == [0]  # one possible start, not repeated
    with pytest.raises(UserError, match="long enough"):
        chunk_starts([0], [49], [0], 4, 50)


def test_store_round_trip_and_replace(tmp_path):
    target = demonstrations()
    curves = position_curves(frame_errors(fake_policy(target), target), resamples=200, seed=0)
    store = Store(tmp_path / "p.db")
    run = store.ensure_run("M1", 0, mixer="mamba")
    other = store.ensure_run("B0", 0, mixer="attention")
    assert store.replace_probe(run.id, "ds", "40-49", curve_rows(curves, 3, 0)) == len(METRICS) * H
    store.replace_probe(other.id, "ds", "40-49", curve_rows(curves, 3, 0))
    store.replace_probe(run.id, "ds", "all", curve_rows(curves, 3, 0))
    back = curves_from_records(store.probe_rows(dataset="ds", split="40-49"))
    assert list(back) == ["B0 seed 0", "M1 seed 0"]
    for m in METRICS:
        np.testing.assert_array_equal(back["M1 seed 0"][m].value, curves[m].value)
        np.testing.assert_array_equal(back["M1 seed 0"][m].ci_high, curves[m].ci_high)
    rec = store.probe_rows(models=["M1"], split="40-49")[0]
    assert (rec.frames, rec.samples, rec.probe_seed, rec.dataset) == (6, 3, 0, "ds")
    # A re-run replaces that run's rows on that split only, in one go.
    store.replace_probe(run.id, "ds", "40-49", curve_rows({"mse_gripper": curves["mse_gripper"]}, 1, 9))
    assert {r.metric for r in store.probe_rows(models=["M1"], split="40-49")} == {"mse_gripper"}
    assert len(store.probe_rows(models=["B0"])) == len(store.probe_rows(split="all")) == len(METRICS) * H


def test_store_on_postgres(postgres_url):
    from sqlalchemy import text

    target = demonstrations(frames=2)
    rows = curve_rows(position_curves(frame_errors(target, target), resamples=10), 1, None)
    store = Store(postgres_url)
    try:
        run = store.ensure_run("probe-pg", 0)
        for _ in range(2):  # the second replaces the first within its transaction
            store.replace_probe(run.id, "lerobot/libero@v3.0", "last:10", rows)
        back = store.probe_rows(models=["probe-pg"])
        assert len(back) == len(rows) and back[0].probe_seed is None
        assert {(r.metric, r.value) for r in back} == {(m, 1.0 if m == "gripper_agreement" else 0.0) for m in METRICS}
    finally:
        with store.engine.begin() as c:  # the run's probe rows go with it (ON DELETE CASCADE)
            c.execute(text("DELETE FROM runs WHERE label = 'probe-pg'"))
        assert store.probe_rows(models=["probe-pg"]) == []
        store.close()


def test_plot_curves(tmp_path):
    target = demonstrations()
    curves = position_curves(frame_errors(fake_policy(target), target), resamples=200)
    out = plot_curves({"B0 seed 0": curves, "M1 seed 0": curves}, tmp_path / "p.png", "title")
    assert out.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


# --------------------------------------------------------------------- end to end, tiny preset (no simulator)

CHUNK = 8
EPISODE_FRAMES = (14, 6, 12)  # the middle one is shorter than a chunk


def _action(episode: int, t: int) -> np.ndarray:
    a = np.full(7, episode + t / 100, dtype=np.float32)
    a[6] = 1.0 if t % 3 else -1.0
    return a


@pytest.fixture(scope="module")
def tiny(tmp_path_factory):
    """A LIBERO-shaped dataset whose actions name their episode and frame, and B0/M1 checkpoints on it."""
    from smolmamba_cli import experts as E
    from smolmamba_cli.data.datasets import ACTION, IMAGE, IMAGE2, STATE, open_training_data, resolve_source
    from smolmamba_cli.data.tiny_dataset import write_dataset

    root = tmp_path_factory.mktemp("probe")
    rng = np.random.default_rng(0)
    episodes = [
        [
            {
                IMAGE: rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                IMAGE2: rng.integers(0, 255, (32, 32, 3), dtype=np.uint8),
                STATE: rng.normal(size=8).astype(np.float32),
                ACTION: _action(e, t),
                "task": f"task {e}",
            }
            for t in range(n)
        ]
        for e, n in enumerate(EPISODE_FRAMES)
    ]
    ds = write_dataset(root / "ds", episodes)
    ckpts = {}
    for mixer in ("attention", "mamba"):
        cfg = E.make_config(mixer, "tiny", device="cpu", chunk_size=CHUNK, n_action_steps=CHUNK)
        pre, post = E.make_processors(cfg, open_training_data(resolve_source(str(ds)), cfg).stats)
        ckpts[mixer] = E.save_pretrained(root / mixer, E.make_policy(cfg, "cpu"), pre, post, {"seed": 3})
    return root, ds, ckpts


@pytest.mark.slow
def test_predict_chunks_targets_noise_and_units(tiny):
    import torch

    from smolmamba_cli.data.datasets import open_training_data, resolve_source
    from smolmamba_cli.evaluation.probe import predict_chunks
    from smolmamba_cli.experts import load_pretrained

    _, ds, ckpts = tiny
    policy, pre, post, _ = load_pretrained(ckpts["mamba"], "cpu")
    data = open_training_data(resolve_source(str(ds)), policy.config)
    starts = chunk_starts(data.episode_from, data.episode_to, [0, 1, 2], 2, CHUNK)
    assert starts == [0, 6, 20, 24]  # episode 1 (6 frames) has no whole chunk
    pred, target = predict_chunks(policy, pre, post, data.dataset, starts, 2, seed=1, batch_size=3)
    assert pred.shape == (4, 2, CHUNK, 7) and target.shape == (4, CHUNK, 7)
    expected = [[_action(e, t + k) for k in range(CHUNK)] for e, t in ((0, 0), (0, 6), (2, 0), (2, 4))]
    np.testing.assert_allclose(target, np.array(expected), rtol=1e-6)
    # The noise of a frame and sample does not depend on the batching; two samples differ.
    again, _ = predict_chunks(policy, pre, post, data.dataset, starts, 2, seed=1, batch_size=1)
    np.testing.assert_allclose(again, pred, atol=1e-5)
    assert not np.allclose(pred[:, 0], pred[:, 1])
    # Predictions come back in the dataset's units: a policy answering 0 (normalized) gives the mean action.
    policy.predict_action_chunk = lambda batch, noise: torch.zeros(len(noise), CHUNK, 7)
    zero, _ = predict_chunks(policy, pre, post, data.dataset, starts[:1], 1, seed=1, batch_size=1)
    np.testing.assert_allclose(zero[0, 0], np.broadcast_to(data.stats["action"]["mean"], (CHUNK, 7)), rtol=1e-5)


@pytest.mark.slow
def test_smva_probe_end_to_end(tiny):
    root, ds, ckpts = tiny
    db, png = root / "r.db", root / "probe.png"
    args = [
        "probe",
        "--checkpoints",
        f"{ckpts['attention']},{ckpts['mamba']}",
        "--dataset",
        str(ds),
        "--episodes",
        "0-2",
        "--frames-per-episode",
        "2",
        "--samples",
        "2",
        "--resamples",
        "200",
        "--device",
        "cpu",
        "--db",
        str(db),
        "--plot",
        str(png),
    ]
    result = CliRunner().invoke(app, args)
    assert result.exit_code == 0, result.output
    assert "B0 seed 3: 4 frames from 3 episodes x 2 samples" in result.output and f"wrote {png}" in result.output
    assert png.read_bytes()[:4] == b"\x89PNG"
    rows = Store(db).probe_rows(dataset=str(ds), split="0-2")
    assert len(rows) == 2 * len(METRICS) * CHUNK
    assert {(r.model, r.seed, r.frames, r.samples) for r in rows} == {("B0", 3, 4, 2), ("M1", 3, 4, 2)}
    runs = {r.label: r for r in Store(db).runs()}
    assert runs["M1"].mixer == "mamba" and runs["M1"].checkpoint == str(ckpts["mamba"])
    # The same seed gives the same numbers; a re-run replaces rather than adds.
    assert CliRunner().invoke(app, args[:-2]).exit_code == 0
    assert [r.value for r in Store(db).probe_rows(dataset=str(ds), split="0-2")] == [r.value for r in rows]


def test_probe_job_checks_its_counts_first(tmp_path):
    from smolmamba_cli.errors import ParamError
    from smolmamba_cli.evaluation.probe import probe_checkpoints

    with pytest.raises(ParamError, match="samples must be >= 1, got 0"):
        next(probe_checkpoints(tmp_path / "x.db", [tmp_path / "nope"], str(tmp_path), samples=0))
    assert not (tmp_path / "x.db").exists()


def test_smva_probe_refuses_bad_input_before_loading(tmp_path, tiny):
    _, ds, ckpts = tiny
    result = CliRunner().invoke(
        app, ["probe", "--checkpoints", str(tmp_path / "nope"), "--dataset", str(ds), "--db", str(tmp_path / "x.db")]
    )
    assert isinstance(result.exception, UserError) and "does not exist" in str(result.exception)
    result = CliRunner().invoke(
        app,
        [
            "probe",
            "--checkpoints",
            str(ckpts["mamba"]),
            "--dataset",
            str(tmp_path / "missing"),
            "--db",
            str(tmp_path / "x.db"),
        ],
    )
    assert isinstance(result.exception, UserError) and "does not exist" in str(result.exception)
    assert not (tmp_path / "x.db").exists()
