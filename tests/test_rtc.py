"""Real-time chunking (evaluation.rtc) on the tiny B0 and M1: lerobot's own RTC, bit for bit, and what its
guidance does to a chunk."""

import dataclasses

import pytest
import torch
from helpers.checkpoints import build_tiny_checkpoint

from smolmamba_cli import experts
from smolmamba_cli.evaluation.rollout import ChunkPolicy
from smolmamba_cli.evaluation.rtc import rtc_chunks, rtc_config, rtc_protocol
from smolmamba_cli.evaluation.spec import Rtc

SETTINGS = Rtc(guidance=5.0, schedule="exp", rtc_overlap=12)  # none of them lerobot's default
STEPS = 4
DELAY, OFFSET = 4, 10  # the left-over: the previous chunk from step OFFSET on, as at N = 10 for call 1 at d = 0


@pytest.fixture(scope="module")
def checkpoints(tmp_path_factory) -> dict:
    root = tmp_path_factory.mktemp("rtc")
    return {mixer: build_tiny_checkpoint(root / mixer, mixer, seed=1) for mixer in ("attention", "mamba")}


@pytest.fixture(scope="module")
def policies(checkpoints) -> dict[str, ChunkPolicy]:
    loaded = {mixer: ChunkPolicy(*experts.load_pretrained(path)[:3]) for mixer, path in checkpoints.items()}
    for chunk_policy in loaded.values():  # fewer denoising steps than the checkpoints' 10, to keep the tests fast
        chunk_policy.policy.config.num_steps = STEPS
    return loaded


def _inputs(rows: int = 1, seed: int = 0):
    """Policy inputs, sampler noise and a previous model-space chunk for `rows` episodes."""
    g = torch.Generator().manual_seed(seed)
    batch = {
        "observation.images.image": torch.rand(rows, 3, 64, 64, generator=g),
        "observation.images.image2": torch.rand(rows, 3, 64, 64, generator=g),
        "observation.state": torch.randn(rows, 8, generator=g),
        "task": ["put the bowl on the plate"] * rows,
    }
    noise = torch.randn(rows, 50, 32, generator=g)
    previous = [0.5 * torch.randn(50, 7, generator=g) for _ in range(rows)]
    return batch, noise, previous


def _state(policy) -> tuple:
    """What rtc_chunks changes for a call and must set back."""
    rtc = policy.config.rtc_config, policy.rtc_processor, policy.model.rtc_processor
    return *rtc, [p.requires_grad for p in policy.parameters()]


def test_the_defaults_are_lerobots_and_the_protocol_records_them():
    from lerobot.policies.rtc.configuration_rtc import RTCConfig

    theirs = RTCConfig()
    ours = rtc_config(Rtc())
    assert (ours.max_guidance_weight, ours.prefix_attention_schedule, ours.execution_horizon) == (
        theirs.max_guidance_weight,
        theirs.prefix_attention_schedule,
        theirs.execution_horizon,
    )
    assert rtc_protocol(Rtc()) == {"guidance": 10.0, "schedule": "linear", "rtc_overlap": 10}
    assert rtc_protocol(SETTINGS) == {"guidance": 5.0, "schedule": "exp", "rtc_overlap": 12}
    config = rtc_config(SETTINGS)
    assert config.enabled and config.prefix_attention_schedule.value == "EXP" and config.execution_horizon == 12


@pytest.mark.parametrize(
    ("field", "value", "message"),
    [
        ("guidance", 0.0, "must be positive"),
        ("schedule", "cosine", "must be one of zeros, ones"),
        ("rtc_overlap", 0, "must be at least 1"),
    ],
)
def test_bad_settings_are_refused(field, value, message):
    from smolmamba_cli.errors import ParamError

    with pytest.raises(ParamError, match=f"^{field} {message}"):
        Rtc(**{field: value})


def test_the_sweeps_protocol_has_rtc_only_when_an_rtc_cell_runs(checkpoints):
    from smolmamba_cli.evaluation.protocol import sweep_protocol

    ckpt = experts.inspect_checkpoint(checkpoints["attention"])
    assert "rtc" not in sweep_protocol(ckpt, ["libero_goal"], 10, 0)
    assert sweep_protocol(ckpt, ["libero_goal"], 10, 0, rtc=SETTINGS)["rtc"] == rtc_protocol(SETTINGS)


def test_b0s_guided_chunk_is_lerobots_own(policies):
    """lerobot's SmolVLAPolicy, built with SETTINGS' RTCConfig (spelled out in lerobot's terms) and given B0's
    weights, gives the same chunk for the same inputs, noise, delay and left-over, bit for bit, at d = 0 as
    at d > 0."""
    from lerobot.configs import RTCAttentionSchedule
    from lerobot.policies.rtc.configuration_rtc import RTCConfig
    from lerobot.policies.smolvla.configuration_smolvla import SmolVLAConfig
    from lerobot.policies.smolvla.modeling_smolvla import SmolVLAPolicy

    from smolmamba_cli.experts.factory import quiet

    ours = policies["attention"]
    fields = {f.name: getattr(ours.policy.config, f.name) for f in dataclasses.fields(SmolVLAConfig) if f.init}
    rtc = RTCConfig(max_guidance_weight=5.0, prefix_attention_schedule=RTCAttentionSchedule.EXP, execution_horizon=12)
    with quiet():
        theirs = SmolVLAPolicy(SmolVLAConfig(**{**fields, "rtc_config": rtc}))
    theirs.load_state_dict(ours.policy.state_dict())
    theirs.eval()
    batch, noise, previous = _inputs()
    left_over = previous[0][OFFSET:]
    before = _state(ours.policy)
    for delay in (0, DELAY):
        actions, raws = rtc_chunks(ours, batch, noise, [left_over], delay, SETTINGS)
        assert _state(ours.policy) == before  # the loaded policy is left as it was
        inputs = ours.preprocessor(dict(batch))
        expected = theirs.predict_action_chunk(
            inputs, noise=noise.clone(), inference_delay=delay, prev_chunk_left_over=left_over[None]
        )
        assert torch.equal(raws[0], expected[0])
        assert torch.equal(torch.from_numpy(actions), ours.postprocessor(expected).float())


def test_a_first_call_is_the_unguided_chunk(policies):
    """No previous chunk (left_over None): lerobot's RTC does not guide, and M1's chunk is ChunkPolicy's."""
    policy = policies["mamba"]
    batch, noise, _ = _inputs()
    actions, raws = rtc_chunks(policy, batch, noise, [None], DELAY, SETTINGS)
    assert (actions == policy(batch, noise)).all()
    assert tuple(raws[0].shape) == (50, 7)


def test_m1_is_pulled_towards_the_left_over(policies, monkeypatch):
    """M1 under RTC: a finite chunk, other than the unguided one, whose first `delay` actions (guidance
    weight 1) come close to the previous chunk's and whose actions past the overlap are guided less; each
    row is guided by its own left-over. Its expert stays differentiable in RTC's grad mode (weights
    frozen, on the CPU through the fused scan's autograd fallback), should RTC take a gradient through it."""
    policy = policies["mamba"]
    batch, noise, previous = _inputs(rows=2, seed=1)
    left_over = [p[OFFSET:] for p in previous]
    model = policy.policy.model
    real, grads = model.denoise_step, []

    def differentiating(**kwargs):
        if torch.is_grad_enabled() and not grads:  # inside RTC's guidance step
            x_t = kwargs["x_t"].detach().requires_grad_()
            grads.append(torch.autograd.grad(real(**{**kwargs, "x_t": x_t}).square().sum(), x_t)[0])
        return real(**kwargs)

    monkeypatch.setattr(model, "denoise_step", differentiating)
    before = _state(policy.policy)
    _, raws = rtc_chunks(policy, batch, noise, left_over, DELAY, SETTINGS)
    monkeypatch.undo()
    assert _state(policy.policy) == before
    assert len(grads) == 1 and torch.isfinite(grads[0]).all() and grads[0].abs().sum() > 0

    _, unguided = rtc_chunks(policy, batch, noise, [None, None], DELAY, SETTINGS)
    for raw, free, prev in zip(raws, unguided, left_over):
        assert torch.isfinite(raw).all() and not torch.allclose(raw, free)
        guided_gap = (raw[:DELAY] - prev[:DELAY]).norm()
        assert guided_gap < 0.1 * (free[:DELAY] - prev[:DELAY]).norm()
        # Past the overlap the weight is 0: those actions are not drawn to the left-over.
        beyond = slice(SETTINGS.rtc_overlap, len(prev))
        assert guided_gap < 0.1 * (raw[beyond] - prev[beyond]).norm()


def test_delay_0_still_blends_the_overlap(policies, monkeypatch):
    """At d = 0 no action is frozen, but the overlap's falling weights still draw the chunk's start to the
    left-over (lerobot's schedule, not a switch-off). M1's guided forwards take the fused CPU scan, as
    its sync forwards do and as the protocol's device says: its weights are frozen for RTC's grad mode."""
    from smolmamba_cli.policies.smolmamba import cpu_fused

    policy = policies["mamba"]
    batch, noise, previous = _inputs(seed=2)
    real, fused = cpu_fused.selective_scan_cpu, []
    monkeypatch.setattr(cpu_fused, "selective_scan_cpu", lambda *a: fused.append(1) or real(*a))
    (raw,) = rtc_chunks(policy, batch, noise, [previous[0][OFFSET:]], 0, SETTINGS)[1]
    monkeypatch.undo()
    assert bool(fused) == cpu_fused.available()
    (free,) = rtc_chunks(policy, batch, noise, [None], 0, SETTINGS)[1]
    prev = previous[0][OFFSET:]
    assert (raw[:2] - prev[:2]).norm() < (free[:2] - prev[:2]).norm()


def test_a_delay_beyond_the_chunk_is_refused(policies):
    batch, noise, previous = _inputs()
    with pytest.raises(ValueError, match="inference delay must be within 0..50"):
        rtc_chunks(policies["attention"], batch, noise, previous, 51, SETTINGS)


def test_the_commands_rtc_flags_make_the_specs_settings(monkeypatch, capsys, tmp_path):
    import sys

    from smolmamba_cli.cli import main
    from smolmamba_cli.commands import eval as eval_command

    specs = []
    monkeypatch.setattr(eval_command, "_sweep", lambda db, spec, *args: specs.append(spec))
    base = ["smva", "eval", "--checkpoint", str(tmp_path), "--suite", "libero_goal", "--horizon", "10"]
    rtc = ["--rtc-guidance", "5", "--rtc-schedule", "exp", "--rtc-overlap", "12"]
    for argv in (base, [*base, *rtc]):
        monkeypatch.setattr(sys, "argv", argv)
        with pytest.raises(SystemExit) as exc:
            main()
        assert exc.value.code == 0
    assert [spec.rtc for spec in specs] == [Rtc(), SETTINGS]
    for flag, value, message in (
        ("--rtc-guidance", "0", "must be positive"),
        ("--rtc-schedule", "cos", "must be one of"),
    ):
        monkeypatch.setattr(sys, "argv", [*base, flag, value])
        with pytest.raises(SystemExit) as exc:
            main()
        err = capsys.readouterr().err.strip()
        assert exc.value.code == 2 and f"{flag} {message}" in err and len(err.splitlines()) == 1


def test_an_rtc_sweep_records_its_settings_and_guides_with_them(checkpoints, policies, monkeypatch, tmp_path):
    """A sweep's rtc cell (simulator faked, tiny M1 real) gives run_trials the spec's settings and stores
    them in its protocol; each later call is guided by the previous chunk from its observation's step on."""
    from helpers.fake_env import FakeEnv, fake_sweep

    from smolmamba_cli.evaluation import rollout, rtc
    from smolmamba_cli.evaluation.spec import SweepSpec
    from smolmamba_cli.evaluation.sweep import run_sweep
    from smolmamba_cli.results.store import Store

    class Pool:
        def get(self, task, camera_size, n):
            return [FakeEnv() for _ in range(n)]

        def close(self):
            pass

    shared = policies["mamba"]  # a fresh ChunkPolicy of it: warmed up in this sweep, whatever ran before
    fresh = ChunkPolicy(shared.policy, shared.preprocessor, shared.postprocessor)
    fake_sweep(monkeypatch, lambda label: fresh, Pool)
    monkeypatch.setattr(rollout, "policy_inputs", lambda obs, language: _inputs(len(obs))[0])
    real, calls = rtc.rtc_chunks, []

    def spy(policy, batch, noise, left_over, delay, settings):
        calls.append(([None if x is None else len(x) for x in left_over], delay, settings))
        return real(policy, batch, noise, left_over, delay, settings)

    monkeypatch.setattr(rtc, "rtc_chunks", spy)
    grid = dict(suites=["libero_goal"], task_ids=[0], horizons=[3], delays=[2], trials=1, max_steps=5, device="cpu")
    with Store(tmp_path / "r.db") as store:
        run_sweep(store, SweepSpec(checkpoints=[checkpoints["mamba"]], executions=["rtc"], rtc=SETTINGS, **grid))
        (record,) = store.records(executions=["rtc"], delays=[2])
        fields = store.protocol_fields()[record.protocol_id]
    assert fields["rtc"] == rtc_protocol(SETTINGS)
    # N = 3, d = 2: calls observe steps 0, 1 and 4; call k's left-over is the previous chunk from s_k - s_{k-1} on.
    # The first unguided and the first guided call are each preceded by their untimed warm-up (rollout.warm_up).
    first, guided, later = ([None], 2, SETTINGS), ([50 - 1], 2, SETTINGS), ([50 - 3], 2, SETTINGS)
    assert calls == [first, first, guided, guided, later]
    assert (record.steps, record.policy_calls, record.error) == (5, 3, None)
