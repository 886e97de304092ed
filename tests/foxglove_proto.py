"""A protobuf message class built from a FileDescriptorSet, as Foxglove builds it from a channel's schema
(the set foxglove-sdk ships, advertised or written with each channel): no class of ours in between."""

from __future__ import annotations

from functools import cache

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory


@cache
def message_class(descriptor_set: bytes, name: str) -> type:
    """The class of message ``name`` (e.g. ``foxglove.RawImage``) in the serialized ``descriptor_set``."""
    fds = descriptor_pb2.FileDescriptorSet.FromString(descriptor_set)
    pool = descriptor_pool.DescriptorPool()
    pending = list(fds.file)
    while pending:  # dependencies first, whatever order the set lists them in
        left = []
        for f in pending:
            try:
                pool.Add(f)
            except TypeError:
                left.append(f)
        assert len(left) < len(pending), "unresolvable descriptor set"
        pending = left
    return message_factory.GetMessageClass(pool.FindMessageTypeByName(name))
