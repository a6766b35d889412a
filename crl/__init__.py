"""Stable contrastive RL (Zheng et al., ICLR 2024): offline goal-conditioned RL from images."""

__version__ = "0.1.0"
