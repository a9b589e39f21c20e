"""Stand-ins for the simulator's environment, and a sweep run on them."""


class FakeEnv:
    """Records its resets, (init state, scene seed), and the actions it is given; succeeds or raises at a
    chosen step."""

    def __init__(self, succeed_at=None, fail_at=None):
        self.succeed_at, self.fail_at = succeed_at, fail_at
        self.actions, self.closed, self.trial, self.resets = [], False, None, []

    def reset_to(self, k, seed=None):
        self.trial, self.actions = k, []
        self.resets.append((k, seed))
        return {"trial": k}

    def step(self, action):
        if len(self.actions) + 1 == self.fail_at:
            raise RuntimeError("MuJoCo exploded\nsecond line")
        self.actions.append(action.copy())
        done = len(self.actions) == self.succeed_at
        return {"trial": self.trial}, float(done), done, False, {"is_success": done}

    def close(self):
        self.closed = True


def tiny_policy_inputs(n: int, language: str, seed: int) -> dict:
    """What the tiny policies read (two 64x64 cameras, an 8-dim state, the task) for n envs, random from `seed`:
    the fake envs' observations turned into policy inputs, as libero.env.policy_inputs turns the simulator's."""
    import torch

    g = torch.Generator().manual_seed(seed)
    return {
        "observation.images.image": torch.rand(n, 3, 64, 64, generator=g),
        "observation.images.image2": torch.rand(n, 3, 64, 64, generator=g),
        "observation.state": torch.randn(n, 8, generator=g),
        "task": [language] * n,
    }


def fake_sweep(monkeypatch, make_policy, pool) -> None:
    """Make `sweep.run_sweep` (and the CLI's sweeps) step `pool`'s fake envs and ask `make_policy(label)` for
    chunks: the grid, store, noise and rounds stay real, only the simulator and the loaded policy are faked."""
    from smolmamba_cli.evaluation import rollout, sweep

    monkeypatch.setattr(rollout, "policy_inputs", lambda obs, language: list(obs))
    monkeypatch.setattr(sweep._Runner, "policy", lambda self, i: make_policy(self.runs.checkpoints[i].label))
    monkeypatch.setattr(sweep, "EnvPool", pool)
