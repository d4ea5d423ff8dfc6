"""Long STATUSTEXTs go out as MAVLink 2 chunks (same id, chunk_seq counting, a short last chunk)."""

from __future__ import annotations

from autopilot.mavlink.ground import _chunks, statustext


def test_a_long_text_is_split_into_chunks_that_join_back():
    text = "Switching to MANUAL denied: no manual control input, and a bit more text to go past 100"
    parts = _chunks(statustext(4, text), 7)
    assert [p.chunk_seq for p in parts] == list(range(len(parts)))
    assert {p.id for p in parts} == {7}
    assert all(len(p.text) == 50 for p in parts[:-1]) and len(parts[-1].text) < 50
    assert "".join(p.text if isinstance(p.text, str) else p.text.decode() for p in parts) == text


def test_a_text_of_exactly_fifty_bytes_ends_with_an_empty_chunk():
    parts = _chunks(statustext(6, "x" * 100), 1)
    assert [len(p.text) for p in parts] == [50, 50, 0]
