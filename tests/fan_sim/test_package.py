"""Importing fan_sim sets up the process for the simulator: EGL rendering unless the
user chose a backend, and a single-threaded OpenBLAS for the small per-frame products,
even when numpy was imported first."""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[2]


def test_blas_is_single_threaded_after_import() -> None:
    code = ("import json, numpy, threadpoolctl, fan_sim; print(json.dumps([i['num_threads'] "
            "for i in threadpoolctl.threadpool_info() if i['internal_api'] == 'openblas']))")
    env = {**os.environ, "OPENBLAS_NUM_THREADS": "2"}
    proc = subprocess.run([sys.executable, "-c", code], cwd=ROOT, env=env, capture_output=True,
                          text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    threads = json.loads(proc.stdout)
    assert threads and set(threads) == {1}
