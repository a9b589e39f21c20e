"""Real robots (and stand-ins for them) under lerobot's own deployment tools: the `smva_mock` robot the
plugin registers, and the `smva robot` commands' work (check a checkpoint against a robot, import
lerobot-rollout's recordings as rollouts)."""
