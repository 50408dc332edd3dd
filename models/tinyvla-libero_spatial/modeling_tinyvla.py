"""Remote-code model of the tiny VLA: a small CNN policy behind OpenVLA's `predict_action` contract.

Shipped beside the weights and loaded with `trust_remote_code=True`, so it imports only torch,
numpy and transformers; the network itself is in `network_tinyvla.py` (torch only, also
shipped), so a run can build it without transformers (`fast_load.py`). Per camera a CNN trunk
(5x5/2, 3x3/2, 3x3 convolutions) gives a 16x16 map;
the agentview trunk is `vision_backbone` and returns patch features (B, N, D) like Prismatic's
featurizer (the vla-sct OpenVLA adapter pools them for SCT's memory). The instruction (OpenVLA's
prompt, word tokens) is mean-pooled and modulates the agentview map (FiLM); each map becomes
spatial-softmax keypoints (Levine et al. 2016) plus a global mean. Keypoints, proprio and the
instruction feed an MLP whose head gives, per future step of the chunk and per action dimension,
logits over the 256 action tokens.

Actions are OpenVLA's tokens: bin edges `linspace(-1, 1, 256)`, token id = vocab_size - bin,
decoded by `clip(vocab_size - id - 1, 0, 254)` into the 255 bin centres, then un-normalised with
q01/q99 of `norm_stats[unnorm_key]["action"]` where its mask is true (the gripper stays in the
dataset's [0, 1], 1 = open). `predict_action` returns the whole chunk (num_actions_chunk, 7) as
OpenVLA-OFT does; proprio is normalised here with the same key's `proprio` q01/q99.

A plain OpenVLA request has one image and no proprio: a missing wrist image or proprio becomes
zeros plus a 0 "present" flag (training drops each at random, `vla-sct train --modality-dropout`),
so the model still answers, from agentview and the instruction alone.
"""

from torch import nn
from transformers import PreTrainedModel

from .configuration_tinyvla import TinyVLAConfig
from .network_tinyvla import ConvTrunk, SpatialSoftmax, TinyVLAMixin

__all__ = ["ConvTrunk", "SpatialSoftmax", "TinyVLAForActionPrediction"]


class TinyVLAForActionPrediction(TinyVLAMixin, PreTrainedModel):
    """`TinyVLAMixin` (network_tinyvla.py) as a transformers model: `from_pretrained`,
    `save_pretrained`, weight initialisation."""

    config_class = TinyVLAConfig
    base_model_prefix = "tinyvla"
    main_input_name = "pixel_values"

    def __init__(self, config):
        super().__init__(config)
        self._build_layers(config)
        self.post_init()

    def _init_weights(self, module):
        if isinstance(module, (nn.Linear, nn.Conv2d)):
            nn.init.kaiming_uniform_(module.weight, a=5**0.5)
            if module.bias is not None:
                nn.init.zeros_(module.bias)
        elif isinstance(module, nn.Embedding):
            nn.init.normal_(module.weight, std=0.1)
