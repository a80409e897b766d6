"""Protobuf schemas as MCAP stores them: a FileDescriptorSet with every dependency."""

from __future__ import annotations

from functools import cache
from typing import Any

from google.protobuf.descriptor_pb2 import FileDescriptorSet


@cache
def file_descriptor_set(message_class: Any) -> bytes:
    """Serialized FileDescriptorSet holding the message's file and its imports, deps first."""
    fds = FileDescriptorSet()
    seen: set[str] = set()

    def add(fd: Any) -> None:
        if fd.name in seen:
            return
        seen.add(fd.name)
        for dep in fd.dependencies:
            add(dep)
        fd.CopyToProto(fds.file.add())

    add(message_class.DESCRIPTOR.file)
    return fds.SerializeToString()
