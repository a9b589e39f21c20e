"""smva: SmolVLA action experts with attention or Mamba-1 temporal mixers, evaluated on LIBERO."""

__version__ = "0.1.0"
