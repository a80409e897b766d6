"""The MCAP layout constants that the recorder's writer (``capture/mcap_writer.py``) and the
readers' scanner (``replay/scan.py``) share: the magic bytes that open and close a file and
the opcodes of the records (from the MCAP specification, as the mcap library's ``Opcode``
numbers them)."""

MAGIC = b"\x89MCAP0\r\n"
"""The 8 bytes at the start and at the end of every MCAP file."""

OP_HEADER = 0x01
OP_FOOTER = 0x02
OP_SCHEMA = 0x03
OP_CHANNEL = 0x04
OP_MESSAGE = 0x05
OP_CHUNK = 0x06
OP_MESSAGE_INDEX = 0x07
OP_CHUNK_INDEX = 0x08
OP_ATTACHMENT = 0x09
OP_STATISTICS = 0x0B
OP_METADATA = 0x0C
OP_DATA_END = 0x0F

DATA_OPCODES = frozenset(
    (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK, OP_MESSAGE_INDEX, OP_ATTACHMENT, OP_METADATA)
)
"""The records a data section may hold between the header and DataEnd."""
