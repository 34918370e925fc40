"""The slave role: what the shared side step is handed to be the environment's side (its half of
the step is the crate's `common/core/src/slave.rs`)."""

from common.control.role import Role

SLAVE = Role(name="slave", peer="master", receives="m2s")
