"""`micron inspect`: duration, start, end, size and per key count, rate and schema; with or without footer."""
from __future__ import annotations

import json
import re

import orchestrator.cli.app as cli
from services.recorder import info as rinfo
from tests.recorder.rec_helpers import NS, T0_NS, heartbeat, key, pose, state, write_timed


def _small(path):
    items = [(i * 0.001, "device/asap/pose", pose(i * 1_000_000, i).encode()) for i in range(2001)]  # 2 s
    items += [(0.5 * i, "session/state", state("treat").encode()) for i in range(5)]
    items += [(1.0, "vision/heartbeat", heartbeat().encode())]
    return write_timed(path, sorted(items, key=lambda x: x[0]), chunk_size=16 * 1024)


def _row(text: str, k: str) -> list[str]:
    line = next(ln for ln in text.splitlines() if ln.strip().startswith(k))
    return line.split()


def test_inspect_prints_what_is_in_the_file(tmp_path, capsys):
    path = _small(tmp_path / "small.mcap")
    assert cli.main(["inspect", str(path)]) == 0
    out = capsys.readouterr().out
    assert "complete" in out
    assert re.search(r"Duration:\s+2\.000 s", out)
    assert f"({T0_NS} ns)" in out and f"({T0_NS + 2_000_000_000} ns)" in out
    assert f"({path.stat().st_size} bytes)" in out
    assert re.search(r"Messages:\s+2007", out) and re.search(r"Keys:\s+3", out)
    assert _row(out, key("device/asap/pose"))[1:] == ["2001", "1000.50", "micron.AsapPose"]
    assert _row(out, key("session/state"))[1:] == ["5", "2.50", "micron.SessionState"]
    assert _row(out, key("vision/heartbeat"))[1:] == ["1", "0.50", "micron.Heartbeat"]
    assert f"Namespace:   {NS}" in out


def test_inspect_reads_a_file_without_footer(tmp_path, capsys):
    full = _small(tmp_path / "full.mcap")
    data = full.read_bytes()
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(data[: len(data) * 2 // 3])      # the writer died two thirds in
    assert cli.main(["inspect", str(cut), "--json"]) == 0
    got = json.loads(capsys.readouterr().out)
    assert got["complete"] is False and got["stopped_at"]
    whole = rinfo.inspect_file(full)
    n = got["keys"][key("device/asap/pose")]["count"]
    assert 0 < n < whole.channels[key("device/asap/pose")].messages
    assert got["messages"] == sum(k["count"] for k in got["keys"].values())
    assert got["keys"][key("device/asap/pose")]["schema"] == "micron.AsapPose"
    assert got["duration_s"] > 0 and got["start_ns"] == T0_NS
    assert cli.main(["inspect", str(cut)]) == 0
    assert "no footer" in capsys.readouterr().out


def test_inspect_refuses_what_is_not_a_recording(tmp_path, capsys):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"not an mcap file at all")
    assert cli.main(["inspect", str(bad)]) == 2
    assert cli.main(["inspect", str(tmp_path / "missing.mcap")]) == 2


def test_inspect_names_corrupt_chunks_of_a_file_with_its_footer(tmp_path, capsys):
    path = _small(tmp_path / "good.mcap")
    from mcap.reader import make_reader
    with open(path, "rb") as f:
        chunks = sorted(make_reader(f).get_summary().chunk_indexes, key=lambda c: c.chunk_start_offset)
    assert len(chunks) >= 3
    target = chunks[1]
    data = bytearray(path.read_bytes())
    middle = target.chunk_start_offset + target.chunk_length // 2
    data[middle:middle + 8] = bytes(b ^ 0xFF for b in data[middle:middle + 8])   # footer and summary untouched
    bad = tmp_path / "bad.mcap"
    bad.write_bytes(bytes(data))
    assert cli.main(["inspect", str(bad)]) == 1
    captured = capsys.readouterr()
    assert "CORRUPT: 1 of" in captured.out and f"#1 at offset {target.chunk_start_offset}" in captured.err
    assert cli.main(["inspect", str(path)]) == 0     # the intact file still passes
    assert "every chunk's CRC checks" in capsys.readouterr().out
