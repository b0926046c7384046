"""The run log's own MCAP writer: what ``mcap``'s readers see (indexes, summary, CRCs), threaded or not."""

from __future__ import annotations

import io
import json
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap.stream_reader import StreamReader

from hiercon_mj.runtime.log import RunLogWriter, read_run
from hiercon_mj.runtime.mcap_writer import McapWriter


def _write(stream: io.BufferedIOBase, *, threaded: bool, chunk_size: int = 2048) -> None:
    w = McapWriter(stream, chunk_size=chunk_size, library="test", threaded=threaded)
    sa = w.register_schema("a", b'{"type":"object"}')
    ca = w.register_channel("/a", sa)
    cb = w.register_channel("/b", sa)
    for k in range(500):
        w.add_message(ca if k % 3 else cb, 1_000_000 * k, json.dumps({"k": k}).encode(), k + 1)
        if k == 250:
            w.flush()
    w.finish()


@pytest.mark.parametrize("threaded", [False, True])
def test_indexed_and_streamed_reads_agree_and_crcs_validate(tmp_path: Path, threaded: bool) -> None:
    path = tmp_path / "x.mcap"
    with open(path, "wb") as f:
        _write(f, threaded=threaded)
    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None and summary.statistics is not None
        assert summary.statistics.message_count == 500 and summary.statistics.chunk_count > 5
        assert summary.statistics.channel_message_counts == {1: 333, 2: 167}
        assert {c.topic for c in summary.channels.values()} == {"/a", "/b"}
        ks = [json.loads(m.data)["k"] for _, _, m in reader.iter_messages(topics=["/b"])]
        assert ks == list(range(0, 500, 3))
        window = [m.log_time for _, _, m in reader.iter_messages(start_time=100_000_000, end_time=110_000_000)]
        assert window == [1_000_000 * k for k in range(100, 110)]
    with open(path, "rb") as f:  # the data section's, every chunk's and the summary's CRCs
        records = list(StreamReader(f, validate_crcs=True).records)
    assert sum(type(r).__name__ == "Message" for r in records) == 500


def test_a_file_cut_before_its_footer_keeps_every_flushed_chunk(tmp_path: Path) -> None:
    path = tmp_path / "log.mcap"
    log = RunLogWriter(path, flush_period_s=1e-9)  # every message flushes its chunk
    log.write("/run/info", 0.0, {"experiment": "x", "robots": ["a"]})
    for k in range(50):
        log.write_robot("a", "pose_true", 0.01 * k, {"x": 1.0, "y": 2.0, "theta": 0.0})
    log._writer._finalize_chunk()  # the worker writes what it was handed; then the process "dies"
    log._writer._queue.put(None)
    log._writer._thread.join()
    log._file.flush()
    log._file.close()
    cut = tmp_path / "cut" / "log.mcap"
    cut.parent.mkdir()
    cut.write_bytes(path.read_bytes())
    run = read_run(cut)
    assert run.truncated and len(run.robot("a", "pose_true")) == 50


def test_threaded_flush_returns_only_when_every_chunk_handed_over_is_written() -> None:
    """A slow disk (each write sleeps): after ``flush`` returns, every message added before it is in the
    stream, so a process that dies then loses nothing it flushed."""
    import time

    class SlowStream(io.BytesIO):
        def write(self, b) -> int:  # type: ignore[override]
            time.sleep(0.02)
            return super().write(b)

    stream = SlowStream()
    w = McapWriter(stream, chunk_size=256, library="test", threaded=True)
    ch = w.register_channel("/a", w.register_schema("a", b'{"type":"object"}'))
    for k in range(200):
        w.add_message(ch, 1_000_000 * k, json.dumps({"k": k}).encode(), k + 1)
    w.flush()
    from mcap.exceptions import EndOfFile

    messages = []
    try:  # the stream has no footer yet: read to where it ends
        for r in StreamReader(io.BytesIO(stream.getvalue())).records:
            if type(r).__name__ == "Message":
                messages.append(r.log_time)
    except EndOfFile:
        pass
    assert messages == [1_000_000 * k for k in range(200)]
    w.finish()
