"""The load a side's model says acts on each joint (gravity, friction), to be taken out of the
disturbance estimate before it becomes the force channel, as a reaction-force observer does:
the operator should feel the slave's contact, not its weight.

Pure: `modelled_load(params, x1, x2)` → force units per joint. `LoadModel` is what a model
needs to be handed; with none (`SideParams.load` None) the step does not call this at all, so
the independent-joint experiment is untouched. A rigid-body model (gravity of an arm from its
URDF) plugs in here as another `LoadModel`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class LoadModel:
    """A modelled joint load: `load(params, x1, x2)` → force units, one per joint."""
    name: str
    load: Callable[[Any, Any, Any], Any]
    params: Any = None


def modelled_load(m: LoadModel, x1: Any, x2: Any) -> Any:
    """The model's load on each joint at position x1 (deg), velocity x2 (deg/s)."""
    return m.load(m.params, x1, x2)


def no_load(params: Any, x1: Any, x2: Any) -> Any:
    return 0.0 * x1


NO_LOAD = LoadModel("none", no_load)
