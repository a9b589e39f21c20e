"""M1 under lerobot's RTC as lerobot-rollout sets it up (config.rtc_config + init_rtc_processor on a policy
whose weights require grad): SmolMambaPolicy.predict_action_chunk freezes them for the call, so it gives
smva's own RTC cells' result (the fused scan), and leaves them requiring grad."""

import torch
from helpers.checkpoints import build_tiny_robot_checkpoint

from smolmamba_cli import experts
from smolmamba_cli.evaluation.rtc import rtc_config, rtc_enabled
from smolmamba_cli.evaluation.spec import Rtc


def test_m1_under_lerobot_rtc_keeps_the_frozen_fused_path(tmp_path):
    policy, pre, _, _ = experts.load_pretrained(build_tiny_robot_checkpoint(tmp_path / "m1", "mamba"), "cpu")
    settings = Rtc(schedule="linear", guidance=10.0, rtc_overlap=10)
    obs = {
        "observation.state": torch.randn(1, 6),
        "observation.images.front": torch.rand(1, 3, 48, 80),
        "observation.images.wrist": torch.rand(1, 3, 48, 80),
        "task": ["pick up the cube"],
    }
    batch = pre(obs)
    noise = torch.randn(1, policy.config.chunk_size, policy.config.max_action_dim)
    left_over = torch.randn(1, 10, 6)

    def chunk():
        return policy.predict_action_chunk(batch, noise=noise, inference_delay=3, prev_chunk_left_over=left_over)

    with rtc_enabled(policy, settings):  # smva's sweeps: the weights frozen by hand
        want = chunk()
    policy.config.rtc_config = rtc_config(settings)  # lerobot-rollout's way: weights left requiring grad
    policy.init_rtc_processor()
    trainable = [p for p in policy.parameters() if p.requires_grad]
    assert trainable
    got = chunk()
    assert torch.equal(got, want), (got - want).abs().max()
    assert all(p.requires_grad for p in trainable)
