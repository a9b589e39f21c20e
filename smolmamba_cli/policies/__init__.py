"""Policies of smva, laid out like lerobot's `lerobot.policies`."""
