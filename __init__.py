"""dynswitch: capture, replay and learning for adaptive switching in myoelectric prostheses."""

__version__ = "0.1.0"
