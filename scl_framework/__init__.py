"""scl-framework: self-supervised continual learning of pedestrian prediction models.

Data flow (strategies may change the trainer's gradients on the way): stream of :class:`~scl_framework.core.frame.Frame` s ->
:class:`~scl_framework.pipeline.aggregation.TaskAggregator` -> TensorDict replay buffers
(:mod:`scl_framework.learning.buffers`) -> :class:`~scl_framework.learning.trainer.Trainer` with
strategy hooks (:mod:`scl_framework.learning.hookspecs`) -> predictor
(:mod:`scl_framework.learning.predictor`) -> evaluation (:mod:`scl_framework.learning.metrics`)
-> tracking plugins.
"""
__version__ = "0.1.0"
