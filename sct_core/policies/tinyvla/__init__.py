"""The tiny VLA: a CNN policy trainable on a laptop CPU, saved as an OpenVLA-shaped checkpoint.

- `configuration_tinyvla.py`, `modeling_tinyvla.py`: the transformers remote code (copied into each
  checkpoint folder, loaded with `trust_remote_code=True`).
- `checkpoint.py`: the instruction tokenizer and writing a checkpoint folder that both
  `AutoModel.from_pretrained` and `OpenVLAPolicy` load.
- docs/tinyvla.md: architecture, data, training, results.
"""

from sct_core.policies.tinyvla.configuration_tinyvla import TinyVLAConfig
from sct_core.policies.tinyvla.modeling_tinyvla import TinyVLAForActionPrediction

__all__ = ["TinyVLAConfig", "TinyVLAForActionPrediction"]
