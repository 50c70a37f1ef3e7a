"""The paper's experiments: the reproduction grid, its backends, tables, plots and run comparison.

``scl reproduce`` runs every (task order, method, seed) cell as an independent
continual-learning sequence (:func:`scl_framework.drivers.sequence.run_sequence`), locally
in a process pool or as Ray tasks, and turns the per-example errors into the
paper's table, significance tests and figures.
"""

BACKENDS = ("local", "ray")
"""Where the cells of a reproduction run: a local process pool, or Ray tasks."""
