"""A CAN frame as a plain value, so codecs stay free of python-can."""

from __future__ import annotations

from typing import NamedTuple


class Frame(NamedTuple):
    """One classic CAN frame: what a codec builds and what a driver sends."""
    arbitration_id: int
    data: bytes
    is_extended_id: bool = False
    is_remote_frame: bool = False
    dlc: int | None = None          # only for remote frames (data is empty, dlc is requested)

    def hex(self) -> str:
        """`0x001 8A 3C …` — for logs and the CLI."""
        body = "RTR" if self.is_remote_frame else self.data.hex(" ").upper()
        width = 8 if self.is_extended_id else 3
        return f"0x{self.arbitration_id:0{width}X} {body}".rstrip()
