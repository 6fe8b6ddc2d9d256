"""Tell a supervisor that this agent's flight has begun (like systemd's ``READY=1``).

``swarm launch`` gives each agent the write end of a pipe in ``SWARM_READY_FD``; the agent
writes ``READY=1`` once, when its control loop is about to run (airborne, or taken over in
flight).  The supervisor counts a run that exited non-zero without ever getting there as one
of a crash loop however long it lasted (a wrong endpoint that times out after 30 s).  A pipe,
not a file: it works on a full or read-only disk.  Without the variable this does nothing.
"""

from __future__ import annotations

import contextlib
import os
from collections.abc import MutableMapping

READY_FD_ENV = "SWARM_READY_FD"
READY_LINE = b"READY=1\n"


def notify_ready(environ: MutableMapping[str, str] = os.environ) -> bool:
    """Write ``READY=1`` to the supervisor's pipe once; True if it was written."""
    text = environ.pop(READY_FD_ENV, None)
    if text is None or not text.isdigit():
        return False
    fd = int(text)
    try:
        os.write(fd, READY_LINE)
    except OSError:  # the supervisor is gone (EPIPE) or the fd is not ours: nothing to tell
        return False
    finally:
        with contextlib.suppress(OSError):
            os.close(fd)
    return True
