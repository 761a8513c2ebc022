"""pymavlink's MAVLink 2 parser and packer, hardened for input nobody vouches for.

Two fixes over `pymavlink.dialects.v20.common.MAVLink` (2.4.x):
- `check_signature` verifies a signed message's signature *before* it records the
  stream's timestamp. pymavlink stores the timestamp first, so one datagram with a wrong
  key and a future timestamp made every genuine message after it look like a replay
  ("old timestamp") and killed a signed link.
- `parse_datagram` parses one UDP datagram on its own: a partial message in one datagram
  (junk, a truncated packet) can never swallow the start of the next one.

Whatever the bytes, parsing returns messages (BAD_DATA for what does not decode) and
never raises.
"""

from __future__ import annotations

import hashlib
import hmac
import logging
import time

from pymavlink.dialects.v20 import common as mavlink2

log = logging.getLogger(__name__)

SIGNING_EPOCH = 1420070400  # MAVLink 2 signing timestamps count from 2015-01-01 (10 us units)
_SIGNATURE_LEN = 6


def signing_timestamp(unix_time: float) -> int:
    return int((max(unix_time, SIGNING_EPOCH) - SIGNING_EPOCH) * 1e5)


class MavlinkCodec(mavlink2.MAVLink):
    """Encode what the adapter sends (to `file.write`), decode what arrives."""

    def __init__(self, file: object, source_system: int, source_component: int) -> None:
        super().__init__(file, srcSystem=source_system, srcComponent=source_component)
        self.robust_parsing = True
        self.parse_errors = 0  # exceptions pymavlink raised despite robust parsing

    def enable_signing(self, key: bytes, link_id: int) -> None:
        """Sign everything sent; drop unsigned or badly signed messages received."""
        signing = self.signing
        signing.secret_key = key
        signing.sign_outgoing = True
        signing.link_id = link_id
        signing.allow_unsigned_callback = None
        signing.timestamp = signing_timestamp(time.time())

    @property
    def signing_enabled(self) -> bool:
        return self.signing.secret_key is not None

    def check_signature(self, msgbuf: bytearray, srcSystem: int, srcComponent: int) -> bool:
        key = self.signing.secret_key
        if key is None or len(msgbuf) < _SIGNATURE_LEN + 7:
            return False
        digest = hashlib.sha256(bytes(key) + bytes(msgbuf[:-_SIGNATURE_LEN])).digest()
        if not hmac.compare_digest(digest[:_SIGNATURE_LEN], bytes(msgbuf[-_SIGNATURE_LEN:])):
            return False  # forged or corrupt: no timestamp is recorded
        return bool(super().check_signature(msgbuf, srcSystem, srcComponent))

    def parse_datagram(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """The messages in one datagram; a message cut off at its end is dropped."""
        self._reset_parser()
        try:
            return self.parse_stream(data)
        finally:
            self._reset_parser()

    def parse_stream(self, data: bytes) -> list[mavlink2.MAVLink_message]:
        """The messages completed by `data` (a byte stream: serial)."""
        try:
            return list(self.parse_buffer(data) or ())
        except Exception as exc:  # noqa: BLE001 - hostile bytes must never stop the I/O thread
            self.parse_errors += 1
            log.debug("MAVLink parse error: %s", exc)
            self._reset_parser()
            return []

    def _reset_parser(self) -> None:
        self.buf = bytearray()
        self.buf_index = 0
        self.expected_length = mavlink2.HEADER_LEN_V1 + 2
        self.have_prefix_error = False
