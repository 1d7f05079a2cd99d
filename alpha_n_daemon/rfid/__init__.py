"""The RFID Reading System's pure side (paper section 4): the data-block payload, the Table 1
tag-code codec and the `[rfid]` config. The MFRC522 hardware driver lives in
alpha_n_daemon/drivers/mfrc522.py; docs/rfid-tags.md describes the tag format."""

from alpha_n_daemon.rfid.payload import (
    NotAlphaNTagError,
    TagPayload,
    decode_payload,
    encode_payload,
)
from alpha_n_daemon.rfid.table1 import (
    InvalidTagCodeError,
    NodeRole,
    TagCode,
    code_for_route_position,
    decode_code,
    parse_code,
    role_for_route_position,
)

__all__ = [
    "InvalidTagCodeError",
    "NodeRole",
    "NotAlphaNTagError",
    "TagCode",
    "TagPayload",
    "code_for_route_position",
    "decode_code",
    "decode_payload",
    "encode_payload",
    "parse_code",
    "role_for_route_position",
]
