"""`amv-sitl` (python -m sim.launcher): one clear error line for what it cannot do, and a clean stop
(both children gone) on SIGTERM."""

from __future__ import annotations

import os
import random
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import pytest

pytestmark = pytest.mark.timeout(60)

REPO = Path(__file__).resolve().parents[2]


def _bindable(kind: int, port: int) -> bool:
    with socket.socket(socket.AF_INET, kind) as s:
        try:
            s.bind(("0.0.0.0", port))
            return True
        except OSError:
            return False


def free_instance() -> int:
    """An instance 3..9 whose PX4-style ports (sim TCP 4560+I, ground UDP 14580+I, 18570+I) are free."""
    inst = list(range(3, 10))
    random.shuffle(inst)
    for i in inst:
        if _bindable(socket.SOCK_STREAM, 4560 + i) and all(
                _bindable(socket.SOCK_DGRAM, p) for p in (14580 + i, 18570 + i)):
            return i
    pytest.skip("no free vehicle instance among 3..9")


def launcher(*args: str, env=None, timeout_s: float = 30.0) -> subprocess.CompletedProcess:
    p = subprocess.Popen([sys.executable, "-m", "sim.launcher", *args], cwd=REPO, env=env,
                         stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    try:
        so, se = p.communicate(timeout=timeout_s)
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
    return subprocess.CompletedProcess(p.args, p.returncode, so, se)


def children_of_instance(instance: int) -> dict[int, str]:
    """Processes (from /proc) running our plant or autopilot for this instance."""
    marks = (f"sitl.main --instance {instance}", f"autopilot.main --instance {instance}")
    found = {}
    for d in os.listdir("/proc"):
        if not d.isdigit():
            continue
        try:
            raw = Path(f"/proc/{d}/cmdline").read_bytes()
            state = Path(f"/proc/{d}/stat").read_text().rsplit(")", 1)[1].split()[0]
        except OSError:
            continue
        cmd = raw.replace(b"\0", b" ").decode(errors="replace")
        if state != "Z" and any(m in cmd for m in marks):
            found[int(d)] = cmd
    return found


def test_busy_port_is_one_clear_error_line():
    instance = free_instance()
    port = 4560 + instance
    blocker = socket.socket()
    blocker.bind(("0.0.0.0", port))
    blocker.listen(1)
    try:
        res = launcher("--instance", str(instance), "--lockstep-max")
    finally:
        blocker.close()
    err = res.stderr.strip()
    assert res.returncode != 0
    assert len(err.splitlines()) == 1, err
    assert str(port) in err and "busy" in err
    assert "Traceback" not in res.stderr + res.stdout
    assert not children_of_instance(instance), "nothing may be started on a busy port"


def test_viewer_without_a_display_is_refused():
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    res = launcher("--viewer", "--instance", str(free_instance()), env=env)
    assert res.returncode != 0
    err = res.stderr.strip()
    assert len(err.splitlines()) == 1 and "display" in err.lower(), err


@pytest.mark.parametrize("extra", [[], ["--scenario", "paper"]])
def test_out_without_duration_exits_2(tmp_path, extra):
    res = launcher("--out", str(tmp_path / "o"), "--instance", str(free_instance()), *extra)
    assert res.returncode == 2, res.stderr
    assert "--duration" in res.stderr and len(res.stderr.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_sigterm_stops_an_open_ended_run_and_both_children(tmp_path):
    instance = free_instance()
    out = tmp_path / "launcher.out"
    with open(out, "w") as f:
        p = subprocess.Popen([sys.executable, "-m", "sim.launcher", "--instance", str(instance), "--lockstep-max"],
                             cwd=REPO, stdout=f, stderr=subprocess.STDOUT)
    kids: dict[int, str] = {}
    try:
        deadline = time.monotonic() + 30
        while time.monotonic() < deadline:
            kids = children_of_instance(instance)
            text = out.read_text(errors="replace")
            if len(kids) >= 2 and "simulator connected" in text and "flight stack connected" in text:
                break
            assert p.poll() is None, f"the launcher ended early:\n{text}"
            time.sleep(0.05)
        else:
            pytest.fail(f"plant and autopilot did not both come up:\n{out.read_text()}")
        assert any("sitl.main" in c for c in kids.values()) and any("autopilot.main" in c for c in kids.values())
        t0 = time.monotonic()
        p.send_signal(signal.SIGTERM)
        rc = p.wait(10)
        took = time.monotonic() - t0
        assert took < 6, f"the launcher took {took:.1f} s to stop"
        assert rc != 0 or "stopped" in out.read_text()
        left = {}
        deadline = time.monotonic() + 3
        while time.monotonic() < deadline:
            left = {pid: c for pid, c in children_of_instance(instance).items() if pid in kids}
            if not left:
                break
            time.sleep(0.05)
        assert not left, f"orphans left behind: {left}"
        text = out.read_text()
        assert "amv-sitl: stopped" in text
        assert "Traceback" not in text
    finally:
        if p.poll() is None:
            p.kill()
            p.wait()
        for pid in set(children_of_instance(instance)) & set(kids):  # only the children this launcher started
            try:
                os.kill(pid, signal.SIGKILL)
            except OSError:
                pass
