"""``aicub info``, ``plot``, ``video`` and ``export`` on records that are damaged or hold odd
data: a one-line reason and exit status 1 (or a result), never a traceback."""

from __future__ import annotations

import pytest

from components.analysis import foxglove, plots, video
from components.recorder.writer import RecordWriter
from components.records import info
from components.records.reader import Recording
from protocols import keys
from protocols.messages import Belief
from tests.analysis_records import T0, Reach


def _info(path, tmp_path):
    return info.main([str(path)])


def _plot(path, tmp_path):
    return plots.main([str(path), "-o", str(tmp_path / "figures")])


def _video(path, tmp_path):
    return video.main([str(path), "-o", str(tmp_path / "run.mp4")])


def _export(path, tmp_path):
    return foxglove.main([str(path), "--foxglove", "-o", str(tmp_path / "fox.mcap")])


TOOLS = {"info": _info, "plot": _plot, "video": _video, "export": _export}


@pytest.fixture(scope="module")
def damaged(tmp_path_factory):
    """A cleanly closed record (summary and index intact) whose first chunk's compressed data
    starts with flipped bytes (the zstd frame header: it cannot decompress)."""
    path = tmp_path_factory.mktemp("damaged") / "damaged.mcap"
    Reach(duration=0.3).write(path)
    chunk = min(Recording(path).summary.chunk_indexes, key=lambda c: c.chunk_start_offset)
    # opcode, record length, start and end times, sizes, CRC, "zstd", records length: 53 B
    data_start = chunk.chunk_start_offset + 1 + 8 + 8 + 8 + 8 + 4 + 4 + len("zstd") + 8
    data = bytearray(path.read_bytes())
    for i in range(data_start, data_start + 16):
        data[i] ^= 0xFF
    path.write_bytes(bytes(data))
    return path


@pytest.mark.parametrize("tool", ["plot", "video", "export"])
def test_a_damaged_chunk_is_a_one_line_error(damaged, tool, tmp_path, capsys):
    assert TOOLS[tool](damaged, tmp_path) == 1
    err = capsys.readouterr().err
    assert f"aicub {tool}: {damaged}: its chunks do not decode" in err
    assert "aicub repair --force" in err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


@pytest.mark.parametrize("tool", sorted(TOOLS))
def test_a_directory_is_said_to_be_one(tool, tmp_path, capsys):
    folder = tmp_path / "run.mcap"
    folder.mkdir()
    assert TOOLS[tool](folder, tmp_path) == 1
    assert f"aicub {tool}: {folder}: is a directory" in capsys.readouterr().err


def test_a_closed_record_without_messages_is_closed_cleanly(tmp_path, capsys):
    path = tmp_path / "empty.mcap"
    RecordWriter(path).close()
    assert info.main([str(path)]) == 0
    text = capsys.readouterr().out
    assert "closed:    cleanly" in text and "messages:  0" in text


def test_odd_but_valid_messages_are_plotted_and_exported(tmp_path, capsys):
    """A belief with no joints and one stamped before the simulation started: the plot draws
    an empty panel, the export leaves out the message whose time cannot be an MCAP time."""
    path = tmp_path / "odd.mcap"
    writer = RecordWriter(path)
    for n, (t, key, message) in enumerate(Reach(duration=0.1, images=False).messages()):
        writer.write(key, T0 + round(t * 1e9) + n, message.encode())
    empty = Belief(0.0, 0, "none", "3d", [], [], [], [], [], 0.0, [], [])
    writer.write(keys.belief("none"), T0 + 10**9, empty.encode())
    early = Reach().arm_belief(0.0, 99)
    writer.write(
        keys.belief("early"),
        T0 + 10**9 + 1,
        Belief(**{**vars(early), "t": -1.0, "controller": "early"}).encode(),
    )
    writer.close()
    assert _plot(path, tmp_path) == 0, capsys.readouterr().err
    assert (tmp_path / "figures" / "belief_none.png").stat().st_size > 0
    assert _export(path, tmp_path) == 0, capsys.readouterr().err
    assert "left out: 1 messages (controllers/early/belief: negative sim time)" in (
        capsys.readouterr().out
    )
