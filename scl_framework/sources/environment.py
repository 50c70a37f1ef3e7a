"""The protocol of a stream source: an environment that emits :class:`Frame` s.

Simulated environments and recorded tracker files both implement it, so the
continual-learning loop consumes a simulation exactly as it would a robot's
tracker. Environments are registered under the ``scl_framework.environments``
entry-point group and built by name with ``(agents=..., seed=...)``.
"""
from __future__ import annotations

from typing import Any, Iterator, Protocol, runtime_checkable

from scl_framework.core import registry
from scl_framework.core.frame import Frame
from scl_framework.core.maps import OccupancyMap


@runtime_checkable
class Environment(Protocol):
    """A stream of frames over a static occupancy map.

    ``frames(duration)`` yields one frame every ``DT`` seconds for ``duration``
    seconds; the same constructor arguments (in particular the seed) must give
    the same stream.
    """

    name: str
    occupancy: OccupancyMap

    def frames(self, duration: float) -> Iterator[Frame]: ...


def build_environment(name: str, **options: Any) -> Environment:
    """The registered environment ``name`` built with ``options`` (e.g. ``agents``, ``seed``)."""
    return registry.create("environments", name, options)


def describe_environment(name: str, **options: Any) -> dict[str, Any]:
    """What a simulation of ``name`` with ``options`` is: ``{"env", "class", "agents", "options"}``.

    The class (``module:qualname``) tells apart two environments that carried the same name in
    different versions (``square`` before and after it became the paper's square); ``agents`` is
    the crowd actually simulated (the environment's default where ``options`` give none)."""
    factory = registry.get("environments", name)
    environment = build_environment(name, seed=0, **options)
    return {"env": name, "class": f"{factory.__module__}:{factory.__qualname__}",
            "agents": getattr(environment, "agents", None), "options": dict(sorted(options.items()))}
