"""rechunk.py IN OUT [CHUNK_BYTES]: rewrite an MCAP with every topic interleaved in chunks of
CHUNK_BYTES (default 768 KiB), as a recorder writes them, with the official Python writer.

haulm's own writer gives GNSS fixes chunks of their own; a recorder does not, and reading a
drive's GNSS track then decompresses most of its chunks. Bags rewritten this way measure the
season's reading as a real drive's bags would load it (README, Performance):

    target/ci-venv/bin/python benches/rechunk.py IN.mcap OUT.mcap
"""
import sys
from mcap.reader import make_reader
from mcap.writer import Writer, CompressionType
src, dst = sys.argv[1], sys.argv[2]
size = int(sys.argv[3]) if len(sys.argv) > 3 else 768 * 1024
r = make_reader(open(src, 'rb'))
with open(dst, 'wb') as f:
    w = Writer(f, chunk_size=size, compression=CompressionType.ZSTD)
    w.start(profile='ros2', library='rechunk')
    schemas, chans = {}, {}
    for schema, channel, message in r.iter_messages(log_time_order=True):
        if schema.id not in schemas:
            schemas[schema.id] = w.register_schema(schema.name, schema.encoding, schema.data)
        if channel.id not in chans:
            chans[channel.id] = w.register_channel(channel.topic, channel.message_encoding, schemas[schema.id], channel.metadata)
        w.add_message(chans[channel.id], message.log_time, message.data, message.publish_time, message.sequence)
    w.finish()
