"""Recordings rewritten for a test: another session record, or topics left out."""
from __future__ import annotations

from uam_control import mcap_io


def rewrite(src, dst, *, session=None, drop=(), change=None):
    """A copy of a recording with another session record or without some topics.

    ``change(message)``, for each message read: the data to write in its place, a list of
    them (the message written more than once), or None (as it is)."""
    info = mcap_io.scan(src)
    end = mcap_io.decode_values(info.metadata.get(mcap_io.END_RECORD, {}))
    w = mcap_io.SessionWriter(dst, session=info.session if session is None else session)
    ids = {}
    for m in mcap_io.RecordingReader(src).messages():
        if m.topic in drop:
            continue
        if m.topic not in ids:
            ids[m.topic] = w.add_topic(m.topic, m.type)
        data = change(m) if change is not None else None
        for d in [m.data] if data is None else [data] if isinstance(data, bytes) else data:
            w.write(ids[m.topic], m.log_time, d, m.publish_time, m.sequence)
    w.close(cut_short=bool(end.get('cut_short')),
            end_info={k: v for k, v in end.items()
                      if k not in ('cut_short', 'message_count', 'topic_count')})
    return dst
