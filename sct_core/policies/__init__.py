"""Policies behind the `Policy` protocol: the scripted stand-in, OpenVLA (local) and remote."""
