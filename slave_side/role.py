"""The slave role: what the shared side step is handed to be the environment's side."""

from common.control.role import Role

from slave_side import modes
from slave_side.law import slave_command, slave_safe

SLAVE = Role(name="slave", peer="master", receives="m2s", half=slave_command, safe=slave_safe,
             wave_end=modes.wave_end, matched_reference=modes.matched_reference,
             matched_force=modes.matched_force)
