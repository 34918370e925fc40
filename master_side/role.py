"""The master role: what the shared side step is handed to be the operator's side (its half of
the step is the crate's `common/core/src/master.rs`)."""

from common.control.role import Role

MASTER = Role(name="master", peer="slave", receives="s2m")
