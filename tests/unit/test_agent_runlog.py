"""The run log under SIGKILL: a torn last line never costs the records after it."""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

from swarm_service.agent.runlog import RunLog, read_records

WRITER = """
import sys, itertools
from swarm_service.agent.runlog import RunLog
log = RunLog(sys.argv[1], "f1")
log.write("start", run=int(sys.argv[2]))
print("ready", flush=True)
for i in itertools.count():
    log.write("telemetry", run=int(sys.argv[2]), i=i, K=[0.123456789] * 200)
"""


def test_a_torn_line_is_terminated_by_the_next_process_and_skipped(tmp_path):
    p = tmp_path / "agent.jsonl"
    log = RunLog(p, "f1")
    log.write("start", n=1)
    log.close()
    with open(p, "a") as f:
        f.write('{"t": 1.0, "agent": "f1", "type": "telem')  # died mid-line
    log = RunLog(p, "f1")
    log.write("start", n=2)
    log.write("stop", n=2)
    log.close()
    recs = read_records(p)
    assert [(r["type"], r["n"]) for r in recs] == [("start", 1), ("start", 2), ("stop", 2)]


def test_run_log_survives_repeated_sigkill_of_its_writer(tmp_path):
    p = tmp_path / "agent.jsonl"
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(sys.path)}
    for run in range(4):
        proc = subprocess.Popen([sys.executable, "-c", WRITER, str(p), str(run)],
                                stdout=subprocess.PIPE, env=env)
        try:
            assert proc.stdout is not None and proc.stdout.readline().strip() == b"ready"
            time.sleep(0.05 + 0.03 * run)
        finally:
            proc.send_signal(signal.SIGKILL)
            proc.wait(10)
    recs = read_records(p)
    starts = [r["run"] for r in recs if r["type"] == "start"]
    assert starts == [0, 1, 2, 3]  # every process's first record survived the one before it
    for run in range(4):
        idx = [r["i"] for r in recs if r["type"] == "telemetry" and r["run"] == run]
        assert idx and idx == list(range(len(idx)))  # in order, nothing lost but a torn tail
