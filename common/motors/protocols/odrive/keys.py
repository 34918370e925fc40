"""ODrive CANSimple's config keys (in `[can]`, `common.config.can` composes them)."""

from __future__ import annotations

from dataclasses import dataclass

from common.config.fields import fld
from common.motors.protocols.odrive.codec import VERSIONS


@dataclass(frozen=True)
class OdriveKeys:
    """An ODrive axis: its node and firmware, and whether its encoder is polled."""
    node_id: int = fld(0, "ODrive node id", lo=0, hi=63)
    odrive_firmware: str = fld("0.6", "ODrive firmware family (heartbeat/error layouts)",
                               choices=VERSIONS)
    odrive_poll_encoder: bool = fld(False, "ODrive: RTR-request Encoder_Estimates after each "
                                    "torque command (else rely on the cyclic message)")
