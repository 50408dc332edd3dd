"""Training the tiny VLA (`vla-sct train`): data tensors, the loop, curves."""
