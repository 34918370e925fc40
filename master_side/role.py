"""The master role: what the shared side step is handed to be the operator's side."""

from common.control.role import Role

from master_side import modes
from master_side.law import master_command, master_safe

MASTER = Role(name="master", peer="slave", receives="s2m", half=master_command, safe=master_safe,
              wave_end=modes.wave_end, matched_reference=modes.matched_reference,
              matched_force=modes.matched_force)
