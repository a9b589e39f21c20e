"""lerobot plugin: registers the `smolmamba` policy type, so that lerobot's scripts (lerobot-eval,
lerobot-train, lerobot-record, the async robot client) load a checkpoint of any mixer of smva's registry
(B0, M1, or another of policies/smolmamba/mixers) by path: its config.json names the mixer and holds its
block's width options.

lerobot's `register_third_party_plugins` imports this module; importing the policy package registers
`SmolMambaConfig` with `PreTrainedConfig`, and lerobot finds `SmolMambaPolicy` and
`make_smolmamba_pre_post_processors` beside it by its naming convention. The same holds for
`pi0mamba` / `pi05mamba` (smolmamba_cli.policies.pimamba: lerobot's pi0 / pi0.5 with the action mask and
mixer axes).

It also registers the `smva_mock` robot (`--robot.type=smva_mock`, smolmamba_cli.robot): a robot with no
hardware, for trying a checkpoint under lerobot-rollout and the async robot client.
"""

from smolmamba_cli.policies.pimamba import PI0MambaConfig, PI0MambaPolicy, PI05MambaConfig, PI05MambaPolicy
from smolmamba_cli.policies.smolmamba import SmolMambaConfig, SmolMambaPolicy
from smolmamba_cli.robot.smva_mock import SmvaMock, SmvaMockConfig

__all__ = [
    "PI05MambaConfig",
    "PI05MambaPolicy",
    "PI0MambaConfig",
    "PI0MambaPolicy",
    "SmolMambaConfig",
    "SmolMambaPolicy",
    "SmvaMock",
    "SmvaMockConfig",
]
