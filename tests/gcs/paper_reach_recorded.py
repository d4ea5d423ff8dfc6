"""Driver for test_gcs_paper_reach_recorded: while amv-sitl runs, record the GCS link with
`amv-gcs log record` and fly missions/paper_reach.py; then stop the recorder.

    python tests/gcs/paper_reach_recorded.py INSTANCE OUT_DIR
"""

from __future__ import annotations

import signal
import subprocess
import sys
import time
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def main() -> int:
    instance, out = int(sys.argv[1]), Path(sys.argv[2])
    py = sys.executable
    rec = subprocess.Popen([py, "-m", "gcs.cli", "--connect", "udpin:0.0.0.0:14550", "--sysid", str(instance + 1),
                            "--timeout", "30", "log", "record", str(out / "flight.tlog")], cwd=ROOT)
    time.sleep(1.0)
    script = subprocess.run([py, str(ROOT / "missions" / "paper_reach.py"), "--connect",
                             f"udpin://0.0.0.0:{14540 + instance}"], cwd=ROOT, capture_output=True, text=True,
                            timeout=300)
    (out / "paper_reach.out").write_text(script.stdout)
    rec.send_signal(signal.SIGINT)
    rec.wait(30)
    sys.stdout.write(script.stdout)
    return script.returncode


if __name__ == "__main__":
    sys.exit(main())
