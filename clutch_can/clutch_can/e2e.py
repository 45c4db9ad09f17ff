"""AUTOSAR E2E profile 2 protection of the rig's 8-byte frames.

Layout (the DBC's comment): byte 0 is the CRC-8 (polynomial 0x2F, CRC8H2F, as
``cantools.autosar.end_to_end.compute_profile2_crc``) over bytes 1..7 followed by the data
ID; the low nibble of byte 1 is the alive counter 0..15. The data ID depends on the counter:
``DataIDList[counter] = (E2E_DataID + counter) mod 256`` with ``E2E_DataID`` the message's
DBC attribute, so a frame of one message can never pass as another's, and a frame whose
counter nibble is corrupted fails the CRC as well.

``E2ESender`` keeps one counter per message: each protected frame carries the next counter
(0, 1, ..., 15, 0, ...).

``E2EReceiver`` keeps the last accepted counter of one message (AUTOSAR's ``LastValidCounter``
with ``MaxDeltaCounter`` = 1: the rig's frames come every period, none may be lost). Outcomes
of ``check`` (``Outcome``), in the order they are tested:

- ``BAD_CRC``: byte 0 does not match the CRC of bytes 1..7 and the counter's data ID. The
  frame is refused; the state is untouched (the counter of a corrupted frame means nothing).
- ``INITIAL``: the first frame since start (or ``reset``) with a good CRC: accepted, the state
  takes its counter.
- ``REPEATED``: the counter equals the last one (delta 0: a stuck sender or a frame sent twice):
  refused, the state is unchanged.
- ``WRONG_SEQUENCE``: the counter jumped (delta 2..15 mod 16: frames lost, or a sender that
  restarted): refused, and the state resyncs to it, so the next frame in sequence passes.
- ``RESYNC``: the first frame in sequence after a ``WRONG_SEQUENCE``: accepted (counted apart so a
  bench that keeps losing frames shows).
- ``OK``: the counter is the last one + 1 mod 16: accepted.

``Outcome.accepted`` is True for ``OK``, ``INITIAL`` and ``RESYNC``.
"""

from __future__ import annotations

from enum import Enum

from cantools.autosar.end_to_end import compute_profile2_crc

COUNTER_MODULO = 16


class Outcome(Enum):
    """The result of checking one received frame (see the module docstring)."""

    OK = "ok"
    INITIAL = "initial"
    RESYNC = "resync"
    REPEATED = "repeated"
    WRONG_SEQUENCE = "wrong_sequence"
    BAD_CRC = "bad_crc"

    @property
    def accepted(self) -> bool:
        """Whether the frame's data may be passed on."""
        return self in (Outcome.OK, Outcome.INITIAL, Outcome.RESYNC)


def data_id_list(data_id: int) -> tuple[int, ...]:
    """The 16 data IDs of a message whose ``E2E_DataID`` is ``data_id`` (index: counter)."""
    if not 0 <= data_id <= 255:
        raise ValueError(f"E2E data id {data_id} is not 0..255")
    return tuple((data_id + counter) % 256 for counter in range(COUNTER_MODULO))


def counter_of(payload: bytes | bytearray) -> int:
    """The alive counter of a protected frame (low nibble of byte 1)."""
    return payload[1] & 0x0F


def crc_of(payload: bytes | bytearray, data_ids: tuple[int, ...]) -> int:
    """The profile 2 CRC a frame must carry in byte 0 (over bytes 1.. and the data ID)."""
    crc = compute_profile2_crc(bytes(payload), data_ids[payload[1] & 0x0F])
    if crc is None:  # cantools: fewer than 2 bytes
        raise ValueError("an E2E profile 2 frame needs at least 2 bytes")
    return crc


class E2ESender:
    """Protects the frames of one message: sets its alive counter and CRC."""

    def __init__(self, data_id: int) -> None:
        self.data_ids = data_id_list(data_id)
        self.counter = 0  # the counter the next frame carries

    def protect(self, payload: bytes | bytearray) -> bytearray:
        """A copy of ``payload`` with the next counter in byte 1's low nibble and the CRC in
        byte 0; the counter advances."""
        frame = bytearray(payload)
        frame[1] = (frame[1] & 0xF0) | self.counter
        frame[0] = crc_of(frame, self.data_ids)
        self.counter = (self.counter + 1) % COUNTER_MODULO
        return frame


class E2EReceiver:
    """The receive state of one message: the last accepted counter."""

    def __init__(self, data_id: int) -> None:
        self.data_ids = data_id_list(data_id)
        self.last_counter: int | None = None
        self._resyncing = False

    def reset(self) -> None:
        """Forget the last counter: the next good frame is ``INITIAL``."""
        self.last_counter = None
        self._resyncing = False

    def check(self, payload: bytes | bytearray) -> Outcome:
        """Check one received frame and update the state (see the module docstring)."""
        if len(payload) < 2 or payload[0] != crc_of(payload, self.data_ids):
            return Outcome.BAD_CRC
        counter = payload[1] & 0x0F
        last = self.last_counter
        if last is None:
            self.last_counter = counter
            return Outcome.INITIAL
        delta = (counter - last) % COUNTER_MODULO
        if delta == 0:
            return Outcome.REPEATED
        self.last_counter = counter
        if delta != 1:
            self._resyncing = True
            return Outcome.WRONG_SEQUENCE
        if self._resyncing:
            self._resyncing = False
            return Outcome.RESYNC
        return Outcome.OK
