"""`python -m sitl.owned OWNER CMD...`: run CMD in this process (exec), killed by the kernel
when the process OWNER, its parent, ends (Linux's PR_SET_PDEATHSIG survives the exec).

A launcher rather than subprocess's preexec_fn: the owner (a `gcs` with zenoh's threads) is
multi-threaded, and code run between fork and exec there may deadlock.
"""
import ctypes
import os
import signal
import sys

PR_SET_PDEATHSIG = 1


def main() -> None:
    owner, cmd = int(sys.argv[1]), sys.argv[2:]
    try:
        ctypes.CDLL(None, use_errno=True).prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    except (OSError, AttributeError):
        pass                                   # not Linux: the owner's stop() still ends it
    if os.getppid() != owner:                  # the owner died before we asked
        os._exit(1)
    os.execv(cmd[0], cmd)


if __name__ == "__main__":
    main()
