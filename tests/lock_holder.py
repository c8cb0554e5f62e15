"""Another process holding an output directory's lock, as a running tool does (shared by the
lock tests of test_evaluate.py and test_training.py)."""
from __future__ import annotations

import os
import subprocess
import sys

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))


def hold_lock(path) -> subprocess.Popen:
    """A process that took ``path``'s lock with :func:`baselines.output.lock_out_dir` and holds
    it until killed (``kill()`` then ``wait()`` it)."""
    holder = subprocess.Popen(
        [sys.executable, "-c", "import sys, time\nsys.path.insert(0, sys.argv[2])\n"
         "from baselines.output import lock_out_dir\nlock_out_dir(sys.argv[1])\n"
         "print('held', flush=True)\ntime.sleep(120)\n", str(path), ROOT],
        stdout=subprocess.PIPE, text=True)
    assert holder.stdout.readline().strip() == "held"
    return holder
