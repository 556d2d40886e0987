"""mbrl-tools: model-based planning and planner amortization for continuous control."""

__version__ = "0.1.0"
