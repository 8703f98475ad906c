"""Reading recordings: messages, per-channel counts and the run metadata of an MCAP file written by the recorder."""
from __future__ import annotations

import json
from pathlib import Path
from typing import Iterator

from mcap.exceptions import McapError
from mcap.reader import make_reader

from hil.runtime import messages  # noqa: F401  (registers the runtime and public types)
from hil.runtime import wire


class RecordingError(ValueError):
    """A recording that cannot be read (missing, truncated, corrupt); the message says which file and what."""


def _open(path):
    p = Path(path)
    if not p.exists():
        raise RecordingError(f"{p}: no such recording")
    return open(p, "rb")


def iter_messages(path, topics: str | None = None, decode: bool = True) -> Iterator[tuple[str, int, object]]:
    """Yield (topic, log_time_ns, Message or raw bytes) in log-time order; invalid messages are skipped when decoding."""
    import fnmatch

    try:
        with _open(path) as f:
            reader = make_reader(f)
            for schema, channel, message in reader.iter_messages(log_time_order=True):
                if topics and not fnmatch.fnmatch(channel.topic, topics):
                    continue
                if not decode:
                    yield channel.topic, message.log_time, message.data
                    continue
                try:
                    yield channel.topic, message.log_time, wire.decode(message.data)
                except wire.WireError as e:
                    if e.reason != "unknown_type":
                        continue  # recorded as sent, but not a valid message
                    try:
                        yield channel.topic, message.log_time, wire.decode_unchecked(message.data)
                    except Exception:
                        continue
    except (McapError, EOFError, ValueError, KeyError, OSError) as e:
        if isinstance(e, RecordingError):
            raise
        raise RecordingError(f"{path}: cannot read the recording ({type(e).__name__}: {e}); it may be truncated "
                             "or not an MCAP file (an unfinished recording is repaired by `hil recover FILE`)") from None


def channel_counts(path) -> dict[str, int]:
    """Messages per topic, from the summary's statistics (every channel of one topic summed)."""
    try:
        with _open(path) as f:
            summary = make_reader(f).get_summary()
    except (McapError, EOFError, ValueError, OSError) as e:
        raise RecordingError(f"{path}: cannot read the summary ({type(e).__name__}: {e})") from None
    if summary is None or summary.statistics is None:
        raise RecordingError(f"{path}: no summary section (the recorder did not finish the file; "
                             "`hil recover FILE` repairs it)")
    out: dict[str, int] = {}
    for cid, n in summary.statistics.channel_message_counts.items():
        topic = summary.channels[cid].topic
        out[topic] = out.get(topic, 0) + n
    return out


def run_metadata(path) -> dict:
    """The recorder's `hil.run` metadata record, with config_json and versions_json parsed."""
    with _open(path) as f:
        for rec in make_reader(f).iter_metadata():
            if rec.name == "hil.run":
                meta = dict(rec.metadata)
                for k in ("config_json", "versions_json"):
                    if k in meta:
                        meta[k.removesuffix("_json")] = json.loads(meta.pop(k))
                return meta
    raise RecordingError(f"{path}: no hil.run metadata record")


def metadata_record(path, name: str) -> dict | None:
    """The metadata record `name` of a recording as a dict of strings (None if there is none)."""
    try:
        with _open(path) as f:
            for rec in make_reader(f).iter_metadata():
                if rec.name == name:
                    return dict(rec.metadata)
    except (McapError, EOFError, ValueError, OSError) as e:
        if isinstance(e, RecordingError):
            raise
        raise RecordingError(f"{path}: cannot read its metadata ({type(e).__name__}: {e}); an unfinished "
                             "recording is repaired by `hil recover FILE`") from None
    return None


def is_finished(path) -> bool:
    """True when the recording has its summary and footer (the recorder closed it)."""
    try:
        with _open(path) as f:
            return make_reader(f).get_summary() is not None
    except (McapError, EOFError, ValueError, OSError, RecordingError):
        return False


def recover(path, out=None) -> int:
    """Rewrite an unfinished recording (its recorder was killed) as a finished one with every message that reached
    the file; in place unless `out` is given. Returns the number of messages kept."""
    import os

    from mcap.records import Channel, Message, Metadata, Schema
    from mcap.writer import CompressionType, Writer

    src = Path(path)
    dst = Path(out) if out else src.with_suffix(".recovered.tmp")
    n = 0
    with _open(src) as f, open(dst, "wb") as g:
        w = Writer(g, compression=CompressionType.ZSTD)
        w.start(profile="", library="hil-cosim (recovered)")
        schema_ids: dict[int, int] = {0: 0}
        channel_ids: dict[int, int] = {}
        try:
            for rec in _records(f):
                if isinstance(rec, Schema):
                    schema_ids[rec.id] = w.register_schema(rec.name, rec.encoding, rec.data)
                elif isinstance(rec, Channel):
                    channel_ids[rec.id] = w.register_channel(rec.topic, rec.message_encoding,
                                                             schema_ids.get(rec.schema_id, 0), dict(rec.metadata))
                elif isinstance(rec, Message) and rec.channel_id in channel_ids:
                    w.add_message(channel_ids[rec.channel_id], rec.log_time, rec.data, rec.publish_time, rec.sequence)
                    n += 1
                elif isinstance(rec, Metadata):
                    w.add_metadata(rec.name, dict(rec.metadata) | {"recovered": "true"})
        except Exception:  # the truncation: keep what came before it
            pass
        w.finish()
    if not out:
        os.replace(dst, src)
    return n


def _records(f):
    """Every record of an MCAP stream, chunks opened, until the end or the first damaged record."""
    from mcap.stream_reader import StreamReader

    return StreamReader(f, skip_magic=False, emit_chunks=False).records
