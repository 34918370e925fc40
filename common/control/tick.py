"""A process's tick in one call into the crate (`bindings_tick.rs`), as the shell reaches it.

- `Tick(side_core, guard_core, encoder, phase_flags)`: the side step, the instability guard and,
  with the link's `encoder`, the message's bytes; `.run(...)`, the pure work without the GIL,
  gives the new side and guard states, the command, the packet, the message, the event, whether
  the guard tripped, and the tick record's values.
- `T_S`, `TX_SEQ`, `COMPUTE_US`: the record's fields the shell fills in after the send;
  `RECORD_LEN`: the record's length.
"""

from __future__ import annotations

from common import _core

Tick = _core.Tick
T_S, TX_SEQ, COMPUTE_US = _core.TICK_T_S, _core.TICK_TX_SEQ, _core.TICK_COMPUTE_US
RECORD_LEN: int = _core.TICK_RECORD_LEN
