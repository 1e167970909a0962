"""A node-like module for test_forkserver.py: main() reads sys.argv and the environment."""

import os
import signal
import sys
import time


def main() -> int:
    args = sys.argv[1:]
    print(f'argv {args} value {os.environ.get("FORK_TEST_VALUE")} '
          f'inherited {os.environ.get("FORK_SERVER_ONLY")} ppid {os.getppid()}', flush=True)
    if args and args[0] == 'sleep':
        signal.signal(signal.SIGTERM, lambda *_: sys.exit(7))
        time.sleep(float(args[1]))
        return 0
    if args and args[0] == 'raise':
        raise RuntimeError('the child failed')
    return int(args[0]) if args else 0
