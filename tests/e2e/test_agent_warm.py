"""The agent's work during flight imports nothing: what a first call would import is imported at start-up. A lazy
import in the per-step or per-second path is paid by every agent of a fleet at the same step (50 agents at once
once starved uav-sim and made a whole step's targets late)."""

import subprocess
import sys

_CHECK = """
import sys
import numpy as np
import uav_ctrl.agent  # the daemon's modules, as uav-agent loads them
from uav_ctrl.report import latency_quantiles_ms
before = set(sys.modules)
p50, p99 = latency_quantiles_ms(np.array([0.3, 0.5, 0.4, 2.0]))
assert p50 == 0.45 and abs(p99 - 1.955) < 1e-12, (p50, p99)
print(sorted(set(sys.modules) - before))
"""


def test_the_summarys_latency_quantiles_import_nothing_after_start_up():
    done = subprocess.run([sys.executable, "-c", _CHECK], capture_output=True, text=True, timeout=120)
    assert done.returncode == 0, done.stderr
    assert done.stdout.strip() == "[]", f"imported during flight: {done.stdout.strip()}"
