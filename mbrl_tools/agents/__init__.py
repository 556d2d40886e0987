"""Agents that learn from replay: MPO (+BC) with a distributional critic (`agents.mpo`)."""
