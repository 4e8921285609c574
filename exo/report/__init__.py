"""What the artifacts say: the tables the terminal and the report share, the goals, the paper's
published numbers, the figures, the markup, the animation and the report's player, and the
certificate's statistics.
"""

__all__ = ["animation", "certify", "figures", "goals", "markup", "paper", "player", "summaries"]
