"""What makes a side a master or a slave, as an object the shared side step is handed.

The control core never asks which role it runs: `side_step` and the delay modes call the
role's own pieces. The two instances live in the role packages (`master_side.role.MASTER`,
`slave_side.role.SLAVE`); the batch simulator builds a third that runs both over stacked arrays.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Any, Callable


@dataclass(frozen=True)
class Role:
    name: str                 # "master" or "slave": log topics, key expressions, messages
    peer: str                 # the other side's name
    receives: str             # the link direction this side receives on: "m2s" or "s2m"
    # its half of (16): (law, x1, x2, x1_remote, x2_remote, uf_remote, gain) -> unsaturated u
    half: Callable[..., Any]
    # its safe behaviour: (side params, x1, x2, held position) -> u
    safe: Callable[..., Any]
    # its end of the wave channel: (coupling params, wave state, local, remote, gain, dt)
    #   -> (wave state, u, diag)
    wave_end: Callable[..., tuple]
    # matched mode, the own state the PD compares the remote one with, and the force cut-off:
    #   (coupling params, history, n, local, remote) -> (history, x1_ref, x2_ref, cutoff factor);
    #   see `common.control.delay_modes.matched_command`
    matched_reference: Callable[..., tuple]
    # matched mode, what the side adds to the received force:
    #   (coupling params, force, round trip in samples, local) -> force
    matched_force: Callable[..., Any]
