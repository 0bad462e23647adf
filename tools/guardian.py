"""The watchdog of `synteleop up`: stops every child when `up` dies without stopping them.

`up` (tools.procman.Supervisor) starts this process with a pipe on its stdin
and writes one line per event:

    + PGID SIGNAL GRACE_S   a child started, leading process group PGID, stopped by SIGNAL
    - PGID                  that child was reaped
    exit                    up is stopping its children itself: end quietly

End of file without `exit` means `up` died (SIGKILL, a crash): every group
still listed gets its stop signal (so lcm-logger still flushes on SIGINT), and
SIGKILL once its GRACE_S has passed. A process that left its group (setsid)
escapes; `up`'s own children never do. Standard library only, so it starts
in a few milliseconds, and it ignores SIGINT/SIGHUP: a Ctrl-C or a closed
terminal is `up`'s to handle.
"""

import os
import signal
import sys
import time

Groups = dict[int, tuple[signal.Signals, float]]


def read_groups(lines) -> Groups | None:
    """The groups still running when the pipe ended, or None after an `exit` line."""
    groups: Groups = {}
    for line in lines:
        parts = line.split()
        if parts == ["exit"]:
            return None
        if len(parts) == 4 and parts[0] == "+":
            groups[int(parts[1])] = (signal.Signals(int(parts[2])), float(parts[3]))
        elif len(parts) == 2 and parts[0] == "-":
            groups.pop(int(parts[1]), None)
    return groups


def signal_group(pgid: int, sig: signal.Signals) -> bool:
    """Send sig to process group pgid; False when the group is gone."""
    try:
        os.killpg(pgid, sig)
    except ProcessLookupError:
        return False
    except PermissionError:
        return False
    return True


def stop_groups(groups: Groups, poll_s: float = 0.05) -> None:
    """Each group's stop signal, then SIGKILL for those still alive after their grace [s]."""
    start = time.monotonic()
    deadlines = {pgid: start + grace for pgid, (sig, grace) in groups.items() if signal_group(pgid, sig)}
    while deadlines:
        time.sleep(poll_s)
        now = time.monotonic()
        for pgid, deadline in list(deadlines.items()):
            if not signal_group(pgid, 0):
                del deadlines[pgid]
            elif now >= deadline:
                signal_group(pgid, signal.SIGKILL)
                del deadlines[pgid]


def main() -> int:
    for sig in (signal.SIGINT, signal.SIGHUP):
        signal.signal(sig, signal.SIG_IGN)
    groups = read_groups(sys.stdin)
    if groups:
        stop_groups(groups)
    return 0


if __name__ == "__main__":
    sys.exit(main())
