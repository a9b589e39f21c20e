"""The experts' API in one namespace: `from smolmamba_cli import experts; experts.make_policy(...)`."""

from ..policies.smolmamba.configuration_smolmamba import vlm_available
from .checkpoints import (
                          BACKBONE_SUBDIR,
                          POSTPROCESSOR_FILE,
                          PREPROCESSOR_FILE,
                          RUN_INFO_FILE,
                          Checkpoint,
                          checkpoint_param_counts,
                          inspect_checkpoint,
                          load_pretrained,
                          read_run_info,
                          resolve_checkpoint,
                          save_pretrained,
                          saved_dtypes,
)
from .factory import (
                          LABELS,
                          LIBERO_FEATURES,
                          LIBERO_INPUT_FEATURES,
                          LIBERO_OUTPUT_FEATURES,
                          PAPER_VLM,
                          PRESETS,
                          label_of,
                          make_config,
                          make_policy,
                          make_processors,
                          mixer_name,
)
from .params import expert_counts, param_counts, reduction

__all__ = ["BACKBONE_SUBDIR", "Checkpoint", "LABELS", "LIBERO_FEATURES", "LIBERO_INPUT_FEATURES",
           "LIBERO_OUTPUT_FEATURES", "PAPER_VLM", "POSTPROCESSOR_FILE", "PREPROCESSOR_FILE", "PRESETS", "RUN_INFO_FILE",
           "checkpoint_param_counts", "expert_counts", "inspect_checkpoint", "label_of", "load_pretrained",
           "make_config", "make_policy", "make_processors", "mixer_name", "param_counts", "read_run_info",
           "reduction", "resolve_checkpoint", "save_pretrained", "saved_dtypes", "vlm_available"]
