"""Byte layout of one endpoint file: a header and a ring of fixed-size CAN frame slots.

Every endpoint (one open `EmbeddedBus`) owns one file `<channel dir>/<id>.ring`, mapped
shared by every process on the channel. Only the owner writes the ring; everybody reads it.

Header (offsets in bytes; the fields that change at run time sit on their own 64-byte cache
lines so that the sender's head updates do not invalidate the line readers poll for wake-ups)::

    0    magic  8s  b"DDEVRING"
    8    version u32, slots u32, pid u32, reserved u32
    24   created_s f64  time.time() when the ring was created
    32   closed_s f64   time.time() when its owner shut it down; 0 while open (or if killed)
    64   wait_gen u64   0 = the owner is busy; g > 0 = the owner sleeps in generation g
    128  head u64       number of frames ever written; the next frame gets index `head`
    192  slot[0], slot[1], ... slot[slots - 1]

Slot (88 bytes) for frame index i lives at slot[i % slots]::

    0   seq u64         i once the slot is complete; SEQ_BUSY while it is being written
    8   timestamp f64   time.time() at send, seconds (what SocketCAN stamps at receive)
    16  arbitration_id u32
    20  flags u8        FLAG_* below
    21  dlc u8          the frame's DLC field as python-can gives it (data length in bytes)
    22  length u8       number of valid data bytes (0 for remote frames)
    23  reserved u8
    24  data 64s

The slot is a seqlock: the writer stores SEQ_BUSY, then the body, then seq = i; a reader
that sees seq == i both before and after copying the body has a consistent frame. This is
sound on x86-64 (stores are not reordered with stores, loads not with loads); see
docs/embedded_bus.md for weakly ordered CPUs.
"""

from __future__ import annotations

import struct
from typing import Final

MAGIC: Final = b"DDEVRING"
VERSION: Final = 1

HEADER = struct.Struct("<8sIIIIdd")
CLOSED_OFFSET: Final = 32
F64 = struct.Struct("<d")
WAIT_GEN_OFFSET: Final = 64
HEAD_OFFSET: Final = 128
HEADER_SIZE: Final = 192

U64 = struct.Struct("<Q")
SLOT_BODY = struct.Struct("<dIBBBx64s")
SLOT_SIZE: Final = U64.size + SLOT_BODY.size
SEQ_BUSY: Final = 0xFFFF_FFFF_FFFF_FFFF
#: A whole slot without its data bytes (seq, timestamp, id, flags, dlc, length): a
#: receiver copies a run of slots at once and walks it with iter_unpack, then slices the
#: data out of the copy (DATA_OFFSET) -- one C loop instead of two calls per slot.
SLOT_FIXED = struct.Struct("<QdIBBBx64x")
DATA_OFFSET: Final = 24

# The header fields and every slot's seq are 8-byte aligned (192 = 24 * 8, 88 = 11 * 8), so
# they are also read and written as words of a memoryview cast to "Q": one aligned 8-byte
# load or store each (struct's "<Q" packs byte by byte), and a third of the cost.
WORD: Final = 8
WAIT_GEN_WORD: Final = WAIT_GEN_OFFSET // WORD
HEAD_WORD: Final = HEAD_OFFSET // WORD
FIRST_SLOT_WORD: Final = HEADER_SIZE // WORD
SLOT_WORDS: Final = SLOT_SIZE // WORD

FLAG_EXTENDED: Final = 0x01
FLAG_REMOTE: Final = 0x02
FLAG_ERROR: Final = 0x04
FLAG_FD: Final = 0x08
FLAG_BRS: Final = 0x10
FLAG_ESI: Final = 0x20

#: Ring length used when the bus is opened without `ring_slots`: 16384 frames are 0.4 s of
#: traffic at 40,000 frames/s, so a receiver can be descheduled that long without a loss.
DEFAULT_SLOTS: Final = 16384
MIN_SLOTS: Final = 16
MAX_SLOTS: Final = 1 << 20

#: Data lengths a CAN FD frame may have (ISO 11898-1:2015 DLC 0..15).
FD_LENGTHS: Final = frozenset((0, 1, 2, 3, 4, 5, 6, 7, 8, 12, 16, 20, 24, 32, 48, 64))


def file_size(slots: int) -> int:
    """Size in bytes of an endpoint file holding `slots` frames."""
    return HEADER_SIZE + slots * SLOT_SIZE


def slot_offset(index: int, mask: int) -> int:
    """Byte offset of the slot that holds frame `index` in a ring of `mask + 1` slots."""
    return HEADER_SIZE + (index & mask) * SLOT_SIZE


def valid_slots(slots: int) -> bool:
    """Ring lengths must be powers of two (index -> slot is a mask) within sane bounds."""
    return MIN_SLOTS <= slots <= MAX_SLOTS and slots & (slots - 1) == 0
