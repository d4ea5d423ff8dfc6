"""The MAVLink log protocol over the onboard ULogs, served as PX4's mavlink_log_handler. Sans-IO.

    logs = LogTransfer(LogFolder(path), system_id, component_id)    # one per ground link
    replies = logs.handle(msg, now_us)     # LOG_REQUEST_LIST / _DATA / LOG_ERASE / LOG_REQUEST_END
    out = logs.poll(now_us)                # the LOG_ENTRY / LOG_DATA stream, `per_poll` at a time

PX4's rules, kept here:
- LOG_REQUEST_LIST scans the folder and streams one LOG_ENTRY per log from `start` to `end`
  (clamped to the last log), ids 0..n-1 oldest first, `num_logs` and `last_log_num` filled,
  `time_utc` the file's modification time, `size` its size. With no logs, one LOG_ENTRY with
  num_logs 0 says so.
- LOG_REQUEST_DATA streams LOG_DATA (90 bytes each, `ofs` and `count` filled) from `ofs` for
  `count` bytes or to the end of the file; a request at or past the end gets one LOG_DATA with
  count 0. A new request replaces the running one (clients re-request what they missed).
- LOG_ERASE deletes every log; LOG_REQUEST_END stops any transfer.
Where PX4 stays silent (a data request for a log id that does not exist), a STATUSTEXT says why.
Requests for another system or component are ignored.

The listing is taken at LOG_REQUEST_LIST, so ids stay stable while a client downloads, even while
the current flight's log keeps growing (its size is the one listed; data past it is still sent).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

from mavlink_dialect import mavlink as M

LOG_DATA_LEN = 90
LOG_SUFFIXES = (".ulg", ".px4log")


@dataclass(frozen=True)
class LogEntry:
    path: Path
    size: int
    time_utc: int  # s


class LogFolder:
    """The ULogs of a folder (and its sub-folders, as PX4's dated session folders)."""

    def __init__(self, path: Path | None):
        self.path = Path(path) if path is not None else None

    def entries(self) -> list[LogEntry]:
        if self.path is None or not self.path.is_dir():
            return []
        out = []
        for p in self.path.rglob("*"):
            if p.suffix in LOG_SUFFIXES and p.is_file():
                st = p.stat()
                out.append(LogEntry(p, st.st_size, int(st.st_mtime)))
        out.sort(key=lambda e: (e.time_utc, str(e.path)))
        return out

    def read(self, entry: LogEntry, offset: int, n: int) -> bytes:
        try:
            with open(entry.path, "rb") as f:
                f.seek(offset)
                return f.read(n)
        except OSError:
            return b""

    def erase_all(self) -> int:
        n = 0
        for e in self.entries():
            try:
                e.path.unlink()
                n += 1
            except OSError:
                pass
        return n


def _text(severity: int, text: str):
    return M.MAVLink_statustext_message(severity=severity, text=text[:50].encode())


class LogTransfer:
    def __init__(self, folder: LogFolder, system_id: int = 1, component_id: int = 1, per_poll: int = 64):
        self.folder = folder
        self.system_id, self.component_id = system_id, component_id
        self.per_poll = per_poll
        self._entries: list[LogEntry] | None = None
        self._list_next: int | None = None
        self._list_last = 0
        self._data: list | None = None  # [entry id, entry, offset, remaining]
        self._buffer: tuple[int, int, bytes] | None = None  # (id, offset, bytes) read ahead

    @property
    def busy(self) -> bool:
        return self._list_next is not None or self._data is not None

    def _for_us(self, msg) -> bool:
        return msg.target_system in (0, self.system_id) and msg.target_component in (0, self.component_id)

    def handle(self, msg, now_us: int) -> list:
        mid = msg.get_msgId()
        if mid not in (M.MAVLINK_MSG_ID_LOG_REQUEST_LIST, M.MAVLINK_MSG_ID_LOG_REQUEST_DATA,
                       M.MAVLINK_MSG_ID_LOG_ERASE, M.MAVLINK_MSG_ID_LOG_REQUEST_END) or not self._for_us(msg):
            return []
        if mid == M.MAVLINK_MSG_ID_LOG_REQUEST_LIST:
            self._entries = self.folder.entries()
            self._data = None
            n = len(self._entries)
            self._list_next = min(msg.start, n - 1) if n else 0
            self._list_last = min(msg.end, n - 1) if n else 0
            return []
        if mid == M.MAVLINK_MSG_ID_LOG_REQUEST_DATA:
            if self._entries is None:  # PX4 needs a listing first; take one instead of ignoring the request
                self._entries = self.folder.entries()
            if not 0 <= msg.id < len(self._entries):
                return [_text(M.MAV_SEVERITY_WARNING, f"log {msg.id} does not exist ({len(self._entries)} logs)")]
            self._list_next = None
            entry = self._entries[msg.id]
            remaining = max(0, entry.size - msg.ofs)
            self._data = [msg.id, entry, msg.ofs, min(remaining, msg.count)]
            return []
        if mid == M.MAVLINK_MSG_ID_LOG_ERASE:
            self._list_next = self._data = self._entries = None
            n = self.folder.erase_all()
            return [_text(M.MAV_SEVERITY_INFO, f"{n} logs erased")]
        self._list_next = self._data = None  # LOG_REQUEST_END
        return []

    def poll(self, now_us: int) -> list:
        out = []
        while self._list_next is not None and len(out) < self.per_poll:
            out.append(self._entry_msg(self._list_next))
            if self._list_next >= self._list_last:
                self._list_next = None
            else:
                self._list_next += 1
        while self._data is not None and len(out) < self.per_poll:
            out.append(self._next_data())
        return out

    def _entry_msg(self, i: int):
        entries = self._entries or []
        n = len(entries)
        size, t = (entries[i].size, entries[i].time_utc) if i < n else (0, 0)
        return M.MAVLink_log_entry_message(id=i, num_logs=n, last_log_num=self._list_last, time_utc=t, size=size)

    def _read(self, log_id: int, entry: LogEntry, ofs: int, n: int) -> bytes:
        b = self._buffer
        if b is None or b[0] != log_id or not b[1] <= ofs or ofs + n > b[1] + len(b[2]):
            chunk = self.folder.read(entry, ofs, max(n, LOG_DATA_LEN * self.per_poll))
            self._buffer = b = (log_id, ofs, chunk)
        start = ofs - b[1]
        return b[2][start:start + n]

    def _next_data(self):
        log_id, entry, ofs, remaining = self._data
        data = self._read(log_id, entry, ofs, min(LOG_DATA_LEN, remaining)) if remaining > 0 else b""
        self._data[2] += len(data)
        self._data[3] -= len(data)
        if len(data) < LOG_DATA_LEN or self._data[3] <= 0:
            self._data = None
        return M.MAVLink_log_data_message(id=log_id, ofs=ofs, count=len(data),
                                          data=list(data) + [0] * (LOG_DATA_LEN - len(data)))
