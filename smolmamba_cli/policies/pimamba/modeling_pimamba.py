"""PiMamba policies: lerobot's PI0Policy / PI05Policy with the action mask and mixer axes (actions.py).

Nothing of lerobot is copied: each subclasses lerobot's policy, lets its `__init__` build the model (on
the meta device first for the tiny size, tiny.py), then converts the model's PaliGemmaWithExpertModel.
"""

from __future__ import annotations

from lerobot.policies.pi0.modeling_pi0 import PI0Policy
from lerobot.policies.pi05.modeling_pi05 import PI05Policy

from . import actions, tiny
from .configuration_pimamba import PI0MambaConfig, PI05MambaConfig

MIXER_PREFIX = "model.paligemma_with_expert.action_mixers."  # the state-dict keys a conversion adds


class ActionAxesPolicy:
    """What both families add to lerobot's policy: the tiny build and the conversion."""

    def __init__(self, config, **kwargs):
        lerobot_init = lambda: super(ActionAxesPolicy, self).__init__(config, **kwargs)
        if config.size == "tiny":
            tiny.build_tiny(self, lerobot_init, config)
        else:
            lerobot_init()
        actions.convert(self.model, config)
        self.model.to(config.device)


class PI0MambaPolicy(ActionAxesPolicy, PI0Policy):
    config_class = PI0MambaConfig
    name = "pi0mamba"


class PI05MambaPolicy(ActionAxesPolicy, PI05Policy):
    config_class = PI05MambaConfig
    name = "pi05mamba"
