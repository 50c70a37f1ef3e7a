"""Online EWC (Schwarz et al. 2018, "Progress & Compress: A scalable framework for continual
learning", ICML): one running importance instead of one Fisher per task.

After task k, with F_k the diagonal empirical Fisher of task k at the learned
weights theta_k* (computed as for :class:`~scl_framework.strategies.ewc.EWC`):

    F* <- gamma * F* + F_k,        theta* <- theta_k*

and later tasks pay (lam / 2) * F* (theta - theta*)^2. Memory stays one
importance and one anchor whatever the number of tasks; gamma < 1 lets old tasks
fade (Schwarz et al.'s down-weighting of the past, which keeps the penalty from
growing without bound over a long stream).

Defaults: ``lam=1e6`` (the paper's EWC lambda, so that ``ewc`` and ``ewc-online``
differ only in how importances accumulate), ``gamma=1.0`` (Schwarz et al. tune
gamma per domain and give no single value: 1 keeps every task's importance, as
Huszar's (2018) corrected online penalty does). This is EWC with
``mode="online"``, ``decay=gamma``; the other options are EWC's.
"""
from __future__ import annotations

from scl_framework.learning.per_example import Method
from scl_framework.strategies.ewc import EWC


class EWCOnline(EWC):
    """EWC with one running Fisher importance decayed by gamma and the latest weights as anchor."""

    def __init__(self, lam: float = 1e6, gamma: float = 1.0, per_example: Method = "auto",
                 fisher_examples: int | None = None, seed: int = 0, last_task: bool = True) -> None:
        super().__init__(lam=lam, mode="online", decay=gamma, per_example=per_example,
                         fisher_examples=fisher_examples, seed=seed, last_task=last_task)
        self.gamma = float(gamma)
