"""scl-framework: self-supervised continual learning of pedestrian prediction models.

Data flows one way: stream of :class:`~scl_framework.frames.Frame` s ->
:class:`~scl_framework.aggregation.TaskAggregator` -> TensorDict replay buffers
(:mod:`scl_framework.buffers`) -> :class:`~scl_framework.trainer.Trainer` with
strategy hooks (:mod:`scl_framework.hookspecs`) -> predictor
(:mod:`scl_framework.predictor`) -> evaluation (:mod:`scl_framework.metrics`)
-> tracking plugins.
"""
__version__ = "0.1.0"
