"""Remote-code config of the tiny VLA (shipped beside the weights; imports transformers only).

Field names follow OpenVLA (`norm_stats`, `n_action_bins`) and OpenVLA-OFT (`num_images_in_input`,
`use_proprio`, `num_actions_chunk`, `num_open_loop_steps`) so a caller that knows those checkpoints
reads this one the same way.
"""

from transformers import PretrainedConfig


class TinyVLAConfig(PretrainedConfig):
    model_type = "tinyvla"

    def __init__(
        self,
        norm_stats=None,
        n_action_bins=256,
        text_vocab_size=64,
        pad_token_id=0,
        image_size=64,
        num_images_in_input=2,
        use_proprio=True,
        proprio_dim=8,
        action_dim=7,
        num_actions_chunk=8,
        num_open_loop_steps=4,
        conv_channels=(32, 32, 32),
        num_keypoints=32,
        text_dim=64,
        hidden_size=512,
        head_dim=16,
        **kwargs,
    ):
        self.norm_stats = norm_stats or {}
        self.n_action_bins = n_action_bins
        self.text_vocab_size = text_vocab_size
        self.image_size = image_size
        self.num_images_in_input = num_images_in_input  # 1: agentview; 2: + wrist, channel-stacked (OFT)
        self.use_proprio = use_proprio
        self.proprio_dim = proprio_dim  # eef pos (3), eef quat wxyz (4), gripper opening (1)
        self.action_dim = action_dim
        self.num_actions_chunk = num_actions_chunk
        self.num_open_loop_steps = num_open_loop_steps
        self.conv_channels = list(conv_channels)
        self.num_keypoints = num_keypoints
        self.text_dim = text_dim
        self.hidden_size = hidden_size
        self.head_dim = head_dim
        super().__init__(pad_token_id=pad_token_id, **kwargs)

    @property
    def vocab_size(self):
        """Text tokens, then the `n_action_bins` action tokens at the end (as OpenVLA's last 256)."""
        return self.text_vocab_size + self.n_action_bins
