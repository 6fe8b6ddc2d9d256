"""The agent's progress log (``agents/<id>.log`` under ``swarm launch``): stdlib logging lines
with a timestamp and a level, that never raise into the flight."""

import io
import re

from swarm_service.agent.runner import progress_logger
from swarm_service.ops.demo import _last_line

LINE = re.compile(r"^\d{4}-\d\d-\d\d \d\d:\d\d:\d\d\.\d{3} (INFO|WARNING) f1: .+$")


def test_lines_carry_a_timestamp_and_a_level(tmp_path):
    out = io.StringIO()
    log = progress_logger(out, "f1")
    log.info("f1: waiting for EKF")
    log.warning("f1: run log: cannot write (no space left on device)")
    lines = out.getvalue().splitlines()
    assert len(lines) == 2 and all(LINE.match(ln) for ln in lines), lines
    assert " INFO f1: waiting for EKF" in lines[0] and " WARNING " in lines[1]
    # the demo's live view shows the message, not the stamp
    (tmp_path / "f1.log").write_text(out.getvalue())
    assert _last_line(tmp_path / "f1.log") == "run log: cannot write (no space left on device)"


def test_a_stream_that_fails_loses_the_line_and_raises_nothing(capsys):
    class Full(io.StringIO):
        def write(self, s):
            raise OSError(28, "No space left on device")

    log = progress_logger(Full(), "f1")
    log.info("f1: landing")  # must not raise, nor print logging's traceback
    assert capsys.readouterr().err == ""


def test_loggers_are_not_shared_between_agents():
    a, b = io.StringIO(), io.StringIO()
    progress_logger(a, "f1").info("f1: x")
    progress_logger(b, "f1").info("f1: y")
    assert "f1: y" not in a.getvalue() and "f1: x" not in b.getvalue()
