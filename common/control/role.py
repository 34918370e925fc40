"""What makes a side a master or a slave, as a value the shared side step is handed.

The control core never asks which role it runs: the crate's step is built for the role's name
and calls that role's own half (`common/core/src/master.rs`, `slave.rs`). The two instances live
in the role packages (`master_side.role.MASTER`, `slave_side.role.SLAVE`).
"""

from __future__ import annotations

from dataclasses import dataclass


@dataclass(frozen=True)
class Role:
    name: str                 # "master" or "slave": the crate's role, log topics, key expressions
    peer: str                 # the other side's name
    receives: str             # the link direction this side receives on: "m2s" or "s2m"
