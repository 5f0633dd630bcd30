"""The application around the library: the ``anytime-mcts`` command, the benchmarks, the
evaluation sweeps and the demo. It composes plants and planners (``compose``); the core
(``anytime_mcts`` and ``anytime_mcts.runtime``) never imports it, nor ``plants``."""
