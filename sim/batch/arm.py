"""The reference experiment for an arm of N independent joints: the operator drives every
master joint with Table I, scaled and delayed per joint so that the joints differ, and each
slave joint meets its own wall, placed where its scaled profile pushes into it as joint 0's does
in the paper's experiment."""

from __future__ import annotations

import json

PHASE_STEP_S = 0.25           # joint k's profile starts k · this later (N = 8: within 20 s)
SCALE_STEP = 0.05             # joint k's profile is (1 − k · this) of Table I's


def reference_joints(n: int, wall_deg: float = 3.0) -> list[dict]:
    """The `[[joint]]` entries of the reference arm of `n` joints (n = 1: joint 0 is the
    paper's experiment itself)."""
    out = []
    for k in range(n):
        scale = 1.0 - SCALE_STEP * (k % 8)
        out.append({"operator": {"scale": round(scale, 6), "phase_s": PHASE_STEP_S * (k % 8)},
                    "env": {"wall_position": round(wall_deg * scale, 6)}})
    return out


def _toml_inline(v: object) -> str:
    if isinstance(v, dict):
        return "{" + ", ".join(f"{k} = {_toml_inline(x)}" for k, x in v.items()) + "}"
    if isinstance(v, list):
        return "[" + ", ".join(_toml_inline(x) for x in v) + "]"
    return json.dumps(v)


def arm_overrides(n: int) -> list[str]:
    """`KEY=VALUE` overrides that make a config the reference arm of `n` joints (none for 1)."""
    if n == 1:
        return []
    return [f"joints={n}", f"joint={_toml_inline(reference_joints(n))}"]


def can_arm_overrides(n: int, id_key: str, first_id: int) -> list[str]:
    """The reference arm of `n` joints as drives on one CAN FD bus (what carries eight MIT
    joints at 1 kHz: `common.motors.protocols.mit.arm.check_bus_load`), their ids (`can.ID_KEY`,
    the protocol's) `first_id`, +1, …"""
    joints = [dict(j, can={id_key: first_id + k}) for k, j in enumerate(reference_joints(n))]
    return ["can.fd=true", f"joints={n}", f"joint={_toml_inline(joints)}"]
