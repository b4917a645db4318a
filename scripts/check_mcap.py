#!/usr/bin/env python3
"""Reads askact episode logs with the official MCAP Python reader (interop check).

    python3 -m pip install --target /tmp/pymcap mcap protobuf
    PYTHONPATH=/tmp/pymcap python3 scripts/check_mcap.py RUN_DIR/episodes/*.mcap

For each file: the summary (chunk indexes, channels, schemas, statistics), every
message read back, and the first camera frame decoded with the protobuf descriptor
the file itself carries. Exits non-zero on the first file that does not read.
"""
import sys

from google.protobuf import descriptor_pb2, descriptor_pool, message_factory
from mcap.reader import make_reader


def check(path):
    with open(path, "rb") as fh:
        reader = make_reader(fh)
        summary = reader.get_summary()
        if summary is None or not summary.chunk_indexes:
            raise ValueError("no summary or no chunk index")
        topics = {c.topic: summary.schemas[c.schema_id].name for c in summary.channels.values()}
        count = sum(1 for _ in reader.iter_messages())
        if count != summary.statistics.message_count:
            raise ValueError(f"read {count} messages, statistics say {summary.statistics.message_count}")
        frame = "no frames"
        for schema in summary.schemas.values():
            if schema.encoding != "protobuf":
                continue
            pool = descriptor_pool.DescriptorPool()
            for fd in descriptor_pb2.FileDescriptorSet.FromString(schema.data).file:
                pool.Add(fd)
            cls = message_factory.GetMessageClass(pool.FindMessageTypeByName(schema.name))
            ids = [c.topic for c in summary.channels.values() if c.schema_id == schema.id]
            for _, _, msg in reader.iter_messages(topics=ids):
                m = cls.FromString(msg.data)
                frame = f"{schema.name} {getattr(m, 'width', '?')}x{getattr(m, 'height', '?')} {getattr(m, 'encoding', getattr(m, 'format', '?'))}"
                break
        print(f"ok {path}: {len(summary.chunk_indexes)} chunks, {count} messages, {topics}, {frame}")


def main():
    if len(sys.argv) < 2:
        sys.exit(__doc__)
    for path in sys.argv[1:]:
        try:
            check(path)
        except Exception as err:  # report which file, then stop
            sys.exit(f"BAD {path}: {err}")


if __name__ == "__main__":
    main()
